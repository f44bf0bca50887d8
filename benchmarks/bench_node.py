"""Images/s through the live node over DDS, its start-up time and its memory.

    .venv/bin/python benchmarks/bench_node.py [--seconds 20] [--rate 30] [--size 1280x966]
        [--with-mask] [--profile both|node|camera|none] [--opencv-threads N]

Starts ``sky_filter_node`` as its own process on a private domain with the Fast DDS profile of
config/, publishes real fisheye frames (the committed samples, resized) from this process at
``--rate`` Hz with the sensor-data QoS, and counts the keypoint clouds that come back. Prints the
node's ready time (from its log), output rate, the drops it counted, its resident memory and the
CPU it used (cores: its CPU time over the publishing time).
``--with-mask`` also subscribes to ``~/mask`` (so the node computes and publishes it) and counts
the masks that come back. ``--profile`` says which side has the profile: on a robot the camera
driver is the publisher, in a shell of its own.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2

from sky_filter_ros.ros import local_dds, sample_bag
from sky_filter_ros.ros.messages import image_conversion

DOMAIN = 150 + os.getpid() % 50
local_dds.apply(DOMAIN)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from node_process import cpu_seconds, rss_mb, spin_in_background  # noqa: E402
from rclpy.qos import QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--size", default="1280x966")
    parser.add_argument("--profile", choices=("both", "node", "camera", "none"), default="both",
                        help="which side has the Fast DDS profile: the node, the publisher of "
                             "the frames (the camera driver's place), both or none")
    parser.add_argument("--opencv-threads", type=int,
                        help="the node's opencv_threads parameter (default: the node's, 0)")
    parser.add_argument("--with-mask", action="store_true",
                        help="also subscribe to ~/mask, as a SLAM taking the mask does")
    args = parser.parse_args()
    width, height = map(int, args.size.split("x"))
    env = local_dds.environment(DOMAIN)
    if args.profile in ("camera", "none"):
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    if args.profile in ("node", "none"):  # this process publishes the frames, as a camera driver
        os.environ.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    print(f"Fast DDS profile: {args.profile}")
    node_bin = str(Path(sys.executable).parent / "sky_filter_node")
    started = time.monotonic()
    node_args = [] if args.opencv_threads is None else [
        "--ros-args", "-p", f"opencv_threads:={args.opencv_threads}"]
    proc = subprocess.Popen([node_bin, *node_args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(x.rstrip()) for x in proc.stdout],
                     daemon=True).start()
    while not any("ready in" in x for x in lines) and time.monotonic() - started < 30:
        time.sleep(0.01)
    ready_s = time.monotonic() - started
    print(f"node ready {ready_s:.2f} s after start (process start, imports, model load); "
          f"its log: {next((x for x in lines if 'ready in' in x), 'none')}")

    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    frames = [image_conversion.fill_image(Image(), cv2.resize(im, (width, height)), "bgr8")
              for _, im, _ in sample_bag.sample_images()]
    pub = node.create_publisher(Image, "image", qos_profile_sensor_data)
    received: list[float] = []
    node.create_subscription(PointCloud2, "/sky_filter/keypoints",
                             lambda m: received.append(time.monotonic()), QoSProfile(depth=50))
    masks: list[float] = []
    if args.with_mask:
        node.create_subscription(Image, "/sky_filter/mask",
                                 lambda m: masks.append(time.monotonic()), QoSProfile(depth=50))
    diag: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    executor, spinner = spin_in_background(node)
    while pub.get_subscription_count() == 0 and time.monotonic() - started < 30:
        time.sleep(0.05)
    time.sleep(1.0)
    sent, t0 = 0, time.monotonic()
    rss_start, cpu_start = rss_mb(proc.pid), cpu_seconds(proc.pid)
    while time.monotonic() - t0 < args.seconds:
        msg = frames[sent % len(frames)]
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        sent += 1
        next_due = t0 + sent / args.rate
        time.sleep(max(0.0, next_due - time.monotonic()))
    elapsed = time.monotonic() - t0
    cores = (cpu_seconds(proc.pid) - cpu_start) / elapsed
    time.sleep(1.5)
    in_window = [t for t in received if t0 <= t <= t0 + elapsed + 0.5]
    rss_end = rss_mb(proc.pid)
    values = {kv.key: kv.value for m in diag[-1:] for s in m.status for kv in s.values}
    print(f"published {sent} frames of {width}x{height} at {sent / elapsed:.1f} Hz for "
          f"{elapsed:.0f} s; received {len(in_window)} keypoint clouds: "
          f"{len(in_window) / elapsed:.1f} images/s through the node")
    if args.with_mask:
        got = [t for t in masks if t0 <= t <= t0 + elapsed + 0.5]
        print(f"received {len(got)} masks: {len(got) / elapsed:.1f} masks/s")
    print(f"node counted: received {values.get('received', '?')}, processed "
          f"{values.get('processed', '?')}, dropped_backlog {values.get('dropped_backlog', 0)}, "
          f"missed upstream by their stamps {values.get('missed_upstream', '?')} (recent share "
          f"{values.get('missed_upstream_recent_share', '?')}); "
          f"processing median {values.get('processing_ms_median', '?')} ms, p95 "
          f"{values.get('processing_ms_p95', '?')} ms")
    levels = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}  # a byte in rclpy's message
    print("node status: " + "; ".join(f"{levels[ord(s.level)]} {s.message}"
                                      for m in diag[-1:] for s in m.status))
    print(f"node resident memory: {rss_start:.0f} MB at the start of publishing, "
          f"{rss_end:.0f} MB at the end")
    print(f"node CPU while publishing: {cores:.2f} cores (user + system time of all its "
          f"threads over {elapsed:.0f} s; opencv_threads "
          f"{values.get('opencv_threads', '?')}, of {os.cpu_count()} cores here)")
    proc.terminate()
    proc.wait(10)
    executor.shutdown()  # ends the spin; then the thread, the node and rclpy can go
    spinner.join(5)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
