# This message publishes values for multiple feedback at once. 
JoyFeedback[] array