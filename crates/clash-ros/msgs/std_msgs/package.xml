<?xml version="1.0"?>
<!-- Vendored from Debian's ros-std-msgs 0.5.13 (/usr/share/std_msgs/msg), which ships the .msg files
     without a package.xml; roslibrust's code generator needs one to find the package. -->
<package format="2">
  <name>std_msgs</name>
  <version>0.5.13</version>
  <description>ROS 1 std_msgs message definitions (vendored, unchanged)</description>
  <maintainer email="none@example.invalid">clash</maintainer>
  <license>BSD</license>
</package>
