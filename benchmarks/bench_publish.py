"""What publishing one image output costs: an Image message against its serialized bytes.

    .venv/bin/python benchmarks/bench_publish.py [--frames 300] [--rounds 3]

The node publishes its image outputs (``~/mask``, ``~/ignore_mask``, ``~/image_masked``,
``~/debug_image``) as the CDR bytes ``sky_filter_ros/ros/messages/image_cdr.py`` builds, which
rclpy publishes as they are; a message copies the pixels into its ``array.array``, into
rclpy's C message and into the serialized buffer. This process publishes a 1280x966 mono8 mask
and a 1280x966 bgr8 frame both ways to a subscriber in another process (on a private domain,
with the Fast DDS profile, as the node's benchmarks), at 30 Hz, and prints the CPU time of
this process per publish, build included; rounds alternate the two ways.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
# importing bench_routes applies its private domain, localhost discovery and the Fast DDS
# profile to this process's environment, which the subscriber inherits
import bench_routes  # noqa: E402,F401
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from sky_filter_ros import process_memory  # noqa: E402
from sky_filter_ros.ros.messages import image_cdr, image_conversion  # noqa: E402

SUBSCRIBER = """
import rclpy
from sensor_msgs.msg import Image
rclpy.init()
node = rclpy.create_node("bench_publish_subscriber")
for topic in ("mask", "frame"):
    node.create_subscription(Image, topic, lambda msg: None, 5)
print("ready", flush=True)
try:
    rclpy.spin(node)
except Exception:
    pass
"""


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    process_memory.reuse_frame_buffers()  # as the node's process
    rng = np.random.default_rng(0)
    mask = np.where(rng.random((966, 1280)) > 0.3, 255, 0).astype(np.uint8)
    frame = rng.integers(0, 255, (966, 1280, 3), dtype=np.uint8)
    header = Header(frame_id="camera")
    proc = subprocess.Popen([sys.executable, "-c", SUBSCRIBER], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    proc.stdout.readline()
    rclpy.init()
    try:
        node = rclpy.create_node("bench_publish")
        pubs = {"mask": node.create_publisher(Image, "mask", 5),
                "frame": node.create_publisher(Image, "frame", 5)}
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            time.sleep(0.05)

        def as_message(topic: str, image: np.ndarray) -> None:
            msg = image_conversion.fill_image(Image(), image)
            msg.header = header
            pubs[topic].publish(msg)

        def as_bytes(topic: str, image: np.ndarray) -> None:
            pubs[topic].publish(image_cdr.serialized_image(header, image))

        for r in range(args.rounds):
            for topic, image in (("mask", mask), ("frame", frame)):
                for name, publish in (("message", as_message), ("bytes", as_bytes)):
                    publish(topic, image)  # warm
                    spent = 0.0
                    for _ in range(args.frames):
                        c0 = cpu_s()
                        publish(topic, image)
                        spent += cpu_s() - c0
                        time.sleep(1 / 30)
                    print(f"round {r + 1} {topic:5s} ({image.nbytes / 1e6:.1f} MB) as "
                          f"{name:7s}: {spent * 1e3 / args.frames:.2f} ms CPU a publish",
                          flush=True)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        proc.terminate()
        proc.wait(5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
