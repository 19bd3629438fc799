<?xml version="1.0"?>
<!-- Vendored from Debian's ros-nav-msgs 1.13.1 (/usr/share/nav_msgs/msg), which ships the .msg files
     without a package.xml; roslibrust's code generator needs one to find the package. -->
<package format="2">
  <name>nav_msgs</name>
  <version>1.13.1</version>
  <description>ROS 1 nav_msgs message definitions (vendored, unchanged)</description>
  <maintainer email="none@example.invalid">clash</maintainer>
  <license>BSD</license>
</package>
