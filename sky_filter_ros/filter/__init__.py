"""The algorithm, free of ROS: ORB features and their context, the field of view, the model
file and its forests, the pipeline that classifies each keypoint, the dense mask, the masked
image and the debug overlay.

Everything else in the project (the node, the bag tools, training, evaluation) imports from
here; nothing here imports from them, and nothing here imports rclpy or scikit-learn.
"""
