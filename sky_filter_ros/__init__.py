"""sky_filter_ros: removes sky keypoints from fisheye ORB features for vSLAM front ends."""

__version__ = "0.4.0"
