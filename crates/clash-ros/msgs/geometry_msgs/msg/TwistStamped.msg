# A twist with reference coordinate frame and timestamp
Header header
Twist twist
