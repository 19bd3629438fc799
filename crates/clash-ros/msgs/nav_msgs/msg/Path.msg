#An array of poses that represents a Path for a robot to follow
Header header
geometry_msgs/PoseStamped[] poses
