# Stores the statuses for goals that are currently being tracked
# by an action server
Header header
GoalStatus[] status_list

