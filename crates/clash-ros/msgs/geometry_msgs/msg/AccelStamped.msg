# An accel with reference coordinate frame and timestamp
Header header
Accel accel
