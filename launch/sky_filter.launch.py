"""ros2 launch sky_filter_ros sky_filter.launch.py image:=/camera/image_raw
[camera_info:=/camera/camera_info] [imu:=/camera/imu] [params_file:=...] [namespace:=front]

One launch per camera, each in its own namespace: /front/sky_filter/keypoints and so on."""

import os

from ament_index_python.packages import get_package_share_directory
from launch_ros.actions import Node

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory("sky_filter_ros")
    return LaunchDescription([
        DeclareLaunchArgument("image", default_value="image",
                              description="input sensor_msgs/Image topic"),
        DeclareLaunchArgument("camera_info", default_value="camera_info",
                              description="input sensor_msgs/CameraInfo topic, relayed to "
                              "~/camera_info"),
        DeclareLaunchArgument("imu", default_value="imu",
                              description="input sensor_msgs/Imu topic, read only with "
                              "camera.orientation: gravity"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="the node's namespace: one per camera"),
        DeclareLaunchArgument("params_file",
                              default_value=os.path.join(share, "config", "sky_filter.yaml"),
                              description="parameter YAML"),
        Node(
            package="sky_filter_ros",
            executable="sky_filter_node",
            name="sky_filter",
            namespace=LaunchConfiguration("namespace"),
            output="screen",
            parameters=[LaunchConfiguration("params_file")],
            remappings=[("image", LaunchConfiguration("image")),
                        ("image/compressed", [LaunchConfiguration("image"), "/compressed"]),
                        ("camera_info", LaunchConfiguration("camera_info")),
                        ("imu", LaunchConfiguration("imu"))],
        ),
    ])
