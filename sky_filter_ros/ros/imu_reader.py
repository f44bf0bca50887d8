"""The imu topic, read on a node and an executor of its own, in a thread of its own.

Why not a subscription of the filter node: rclpy's executor rebuilds its wait set from every
entity of a node for each message it takes, and the filter node has some thirty (its
publishers and their QoS event handlers, the parameter services). That cost about 1.1 ms a
message: an IMU at 400 Hz took 45% of a core in the node. A node that holds only this
subscription (no parameter services, no rosout) takes each message for a fraction of that.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu

from sky_filter_ros.ros import rclpy_compat


class ImuReader:
    """Calls ``callback`` with each sensor_msgs/Imu of ``topic`` as the parent node would
    resolve it (its namespace and remappings), until :meth:`close`."""

    def __init__(self, parent: Node, topic: str, callback: Callable[[Any], None]) -> None:
        # resolved by the parent, so a remap given to the filter node (imu:=/camera/imu)
        # holds; the reader takes no arguments of its own (no parameter overrides to refuse)
        resolved = parent.resolve_topic_name(topic)
        self.node = rclpy.create_node(f"{parent.get_name()}_imu",
                                      namespace=parent.get_namespace(), context=parent.context,
                                      use_global_arguments=False, enable_rosout=False,
                                      start_parameter_services=False)
        self.subscription = self.node.create_subscription(Imu, resolved, callback,
                                                          qos_profile_sensor_data)
        self.topic_name = self.subscription.topic_name
        self._executor = SingleThreadedExecutor(context=parent.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="sky_filter_imu", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except ExternalShutdownException:  # the process is stopping
            return
        except rclpy_compat.RCLError:
            # SIGINT shut the context down while spin was making its next wait set
            if self.node.context.ok():
                raise

    def close(self) -> None:
        """Stop taking messages and destroy the reader's node."""
        self._executor.shutdown(timeout_sec=2.0)
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
