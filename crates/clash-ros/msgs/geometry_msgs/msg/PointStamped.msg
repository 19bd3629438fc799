# This represents a Point with reference coordinate frame and timestamp
Header header
Point point
