# This represents an estimated twist with reference coordinate frame and timestamp.
Header header
TwistWithCovariance twist
