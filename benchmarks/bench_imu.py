"""What reading an IMU costs the node (``camera.orientation: gravity``), beside a bare rclpy
subscriber of the same messages.

    .venv/bin/python benchmarks/bench_imu.py [--rate 400] [--seconds 8]

Starts ``sky_filter_node`` as its own process on a private domain, once with
``camera.orientation: unknown`` (no IMU subscription) and once with ``gravity``, and a bare
rclpy node that only takes the messages; publishes sensor_msgs/Imu at ``--rate`` from this
process (no frames) and reports each process's CPU per message and share of a core.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from sky_filter_ros.ros import local_dds

DOMAIN = 150 + os.getpid() % 40
local_dds.apply(DOMAIN)

import rclpy  # noqa: E402
from node_process import cpu_seconds  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

#: the floor: any rclpy node taking these messages with the default executor
BARE = """
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
rclpy.init()
node = rclpy.create_node("sky_filter_imu_bare", start_parameter_services=False,
                         enable_rosout=False)
node.create_subscription(Imu, "imu", lambda msg: None, qos_profile_sensor_data)
print("ready in 0 ms", flush=True)
rclpy.spin(node)
"""


def measure(command: list[str], rate: float, seconds: float) -> tuple[int, float]:
    """(messages published, CPU seconds of the process meanwhile)."""
    proc = subprocess.Popen(command, env=local_dds.environment(DOMAIN), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    started = time.monotonic()
    for line in proc.stdout:
        if "ready in" in line or time.monotonic() - started > 60:
            break
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    node = rclpy.create_node("bench_imu_publisher")
    pub = node.create_publisher(Imu, "imu", qos_profile_sensor_data)
    msg = Imu()
    msg.linear_acceleration.z = 9.81
    msg.orientation_covariance[0] = -1.0
    time.sleep(2.0)  # discovery, and the node's own start-up work
    cpu0, t0, sent = cpu_seconds(proc.pid), time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        pub.publish(msg)
        sent += 1
        time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))
    cpu = cpu_seconds(proc.pid) - cpu0
    proc.terminate()
    proc.wait(10)
    node.destroy_node()
    return sent, cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=400.0)
    parser.add_argument("--seconds", type=float, default=8.0)
    args = parser.parse_args(argv)
    node_bin = str(Path(sys.executable).parent / "sky_filter_node")
    cases = {
        "bare rclpy subscriber": [sys.executable, "-c", BARE],
        "node, camera.orientation unknown": [node_bin, "--ros-args", "-p",
                                             "camera.orientation:=unknown"],
        "node, camera.orientation gravity": [node_bin, "--ros-args", "-p",
                                             "camera.orientation:=gravity"],
    }
    rclpy.init()
    try:
        for name, command in cases.items():
            sent, cpu = measure(command, args.rate, args.seconds)
            print(f"{name:34s}: {sent} IMU messages at {args.rate:.0f} Hz, "
                  f"{cpu / sent * 1e6:5.0f} us of CPU a message, "
                  f"{cpu / args.seconds:5.1%} of a core", flush=True)
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
