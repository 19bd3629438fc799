# This represents a Polygon with reference coordinate frame and timestamp
Header header
Polygon polygon
