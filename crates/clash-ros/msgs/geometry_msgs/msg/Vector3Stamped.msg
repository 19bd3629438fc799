# This represents a Vector3 with reference coordinate frame and timestamp
Header header
Vector3 vector
