"""The ROS side: the node, bag process / play, the demo and the DDS settings.

rclpy and rosbags are imported here and nowhere else; everything below builds on the ROS-free
core one level up (features, model, pipeline, messages by duck typing).
"""
