"""Labelled data readers, keypoint labels, metrics, ``sky-filter evaluate`` and its baselines.

No ROS here: a bag's frames reach :func:`datasets.bag_frames` already decoded, from the caller.
scikit-learn is used for the metrics only, so the runtime core never imports it.
"""
