# This represents an orientation with reference coordinate frame and timestamp.

Header header
Quaternion quaternion
