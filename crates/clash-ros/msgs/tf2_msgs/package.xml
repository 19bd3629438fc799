<?xml version="1.0"?>
<!-- Vendored from Debian's ros-tf2-msgs 0.7.6 (/usr/share/tf2_msgs/msg), which ships the .msg files
     without a package.xml; roslibrust's code generator needs one to find the package. -->
<package format="2">
  <name>tf2_msgs</name>
  <version>0.7.6</version>
  <description>ROS 1 tf2_msgs message definitions (vendored, unchanged)</description>
  <maintainer email="none@example.invalid">clash</maintainer>
  <license>BSD</license>
</package>
