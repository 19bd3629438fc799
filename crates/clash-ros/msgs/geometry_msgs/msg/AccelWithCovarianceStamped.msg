# This represents an estimated accel with reference coordinate frame and timestamp.
Header header
AccelWithCovariance accel
