#A specification of a polygon where the first and last points are assumed to be connected
Point32[] points
