# This expresses an estimated pose with a reference coordinate frame and timestamp

Header header
PoseWithCovariance pose
