<?xml version="1.0"?>
<!-- Vendored from Debian's ros-move-base-msgs 1.14.1 (/usr/share/move_base_msgs/msg), which ships the .msg files
     without a package.xml; roslibrust's code generator needs one to find the package. -->
<package format="2">
  <name>move_base_msgs</name>
  <version>1.14.1</version>
  <description>ROS 1 move_base_msgs message definitions (vendored, unchanged)</description>
  <maintainer email="none@example.invalid">clash</maintainer>
  <license>BSD</license>
</package>
