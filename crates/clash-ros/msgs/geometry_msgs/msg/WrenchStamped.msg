# A wrench with reference coordinate frame and timestamp
Header header
Wrench wrench
