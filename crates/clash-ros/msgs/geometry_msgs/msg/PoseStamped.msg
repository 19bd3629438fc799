# A Pose with reference coordinate frame and timestamp
Header header
Pose pose
