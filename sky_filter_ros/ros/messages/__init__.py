"""ROS messages <-> the core's arrays: images in every encoding, the keypoint cloud, and the
frame's outputs (clouds, masks, masked image, overlay).

The message classes are passed in (duck typing), so these modules import no rclpy and the
tests exercise them without DDS.
"""
