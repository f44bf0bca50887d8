"""sky_filter_training: labelled images -> the model file that the sky_filter_ros node loads."""
