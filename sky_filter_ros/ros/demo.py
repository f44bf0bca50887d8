"""The README's main job: the live node over DDS on the committed fisheye frames.

Three processes on a private DDS domain of this machine: ``sky_filter_node``, ``sky-filter bag
play`` replaying a sample bag of real fisheye frames, and this one, which prints each frame's
kept / removed counts and writes the node's debug overlays, dense masks and masked images as
PNG files.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import cv2

from sky_filter_ros import package_files
from sky_filter_ros.ros import local_dds, sample_bag
from sky_filter_ros.ros.messages import image_conversion, keypoint_cloud

PASSES = 4  # replays of the bag at most, each at half the speed of the last


def _read_image(path: Path) -> Any:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return image


def _script(name: str) -> str:
    """A sibling executable: beside the running one (colcon installs all of them into
    lib/sky_filter_ros/), else beside the interpreter (a venv's bin/), else on PATH."""
    for folder in (Path(sys.argv[0]).resolve().parent, Path(sys.executable).parent):
        if (folder / name).exists():
            return str(folder / name)
    return name


def run(out_dir: Path, rate_hz: float = 2.0, timeout_s: float = 60.0,
        images: list[Path] | None = None) -> int:
    """The live node on the committed samples, or on ``images`` (one camera: the node takes the
    field of view of each frame size from its first frames); returns 0 when every frame came
    back within ``PASSES`` replays."""
    domain = 180 + os.getpid() % 40
    env = local_dds.environment(domain)
    os.environ.update(env)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import Image, PointCloud2

    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        if images:
            arrays = [_read_image(p) for p in images]
            bag = sample_bag.write(Path(tmp) / "frames", rate_hz=rate_hz, images=arrays)
            frames, where = len(arrays), ", ".join(str(p) for p in images)
        else:
            bag = sample_bag.write(Path(tmp) / "fisheye_samples", rate_hz=rate_hz)
            frames = len(sample_bag.sample_images())
            where = f"real fisheye frames from {package_files.require('samples')}"
        print(f"sample bag: {frames} {where} on {sample_bag.TOPIC} (ROS_DOMAIN_ID={domain}, "
              "localhost only)")
        node = subprocess.Popen([_script("sky_filter_node"), "--ros-args", "-r",
                                 f"image:={sample_bag.TOPIC}", "-p",
                                 "publish_sky_keypoints:=true", "-p",
                                 "publish_image_masked:=true"], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        log: list[str] = []

        def read_log(stream: Any) -> None:
            for line in stream:
                log.append(line.rstrip())

        threading.Thread(target=read_log, args=(node.stdout,), daemon=True).start()
        rclpy.init()
        listener = rclpy.create_node("sky_filter_demo")
        clouds: dict[int, Any] = {}
        sky_clouds: dict[int, Any] = {}
        overlays: dict[int, Any] = {}
        masks: dict[int, Any] = {}
        masked: dict[int, Any] = {}

        def keep_first(store: dict[int, Any]) -> Any:
            """A callback keeping the first message of each stamp."""
            def callback(msg: Any) -> None:
                store.setdefault(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg)
            return callback

        qos = QoSProfile(depth=20)
        listener.create_subscription(PointCloud2, "/sky_filter/keypoints", keep_first(clouds),
                                     qos)
        listener.create_subscription(PointCloud2, "/sky_filter/sky_keypoints",
                                     keep_first(sky_clouds), qos)
        listener.create_subscription(Image, "/sky_filter/debug_image", keep_first(overlays), qos)
        listener.create_subscription(Image, "/sky_filter/mask", keep_first(masks), qos)
        listener.create_subscription(Image, "/sky_filter/image_masked", keep_first(masked), qos)
        executor = SingleThreadedExecutor()
        executor.add_node(listener)
        threading.Thread(target=executor.spin, daemon=True).start()
        try:
            end = time.monotonic() + 20
            while not any("ready in" in x for x in log) and time.monotonic() < end:
                if node.poll() is not None:
                    print("\n".join(log), file=sys.stderr)
                    return 1
                time.sleep(0.05)
            print(next(x for x in log if "ready in" in x))
            time.sleep(1.0)  # discovery
            stamps = [sample_bag.stamp_ns(i, rate_hz) for i in range(frames)]
            for attempt in range(1, PASSES + 1):
                speed = 0.5 ** (attempt - 1)
                player = subprocess.run([_script("sky-filter"), "bag", "play", str(bag),
                                         "--rate", str(speed)], env=env,
                                        capture_output=True, text=True, timeout=timeout_s)
                print(player.stdout.strip())
                end = time.monotonic() + 10
                while time.monotonic() < end and not all(
                        t in s for t in stamps for s in (clouds, overlays, masks, masked)):
                    time.sleep(0.1)
                missing = [i for i, t in enumerate(stamps) if t not in clouds]
                if not missing or attempt == PASSES:
                    break
                # the node keeps only its newest frame while it is busy (right for a robot,
                # which wants the latest view): on a loaded machine some frames of a pass are
                # superseded, and a slower replay brings them (same stamps) back
                print(f"frames {missing} did not come back (superseded while the node was busy, "
                      f"or lost on the way); replaying at {rate_hz * speed / 2:g} Hz, pass "
                      f"{attempt + 1} of {PASSES}")
            for line in log:  # which frame decided each camera's FoV depends on arrivals
                if "field of view of" in line:
                    print(line)
            total_kept = total_removed = 0
            for i, stamp in enumerate(stamps):
                if stamp not in clouds:
                    print(f"frame {i}: did not come back")
                    continue
                kept = len(keypoint_cloud.decode(clouds[stamp]))
                sky = sky_clouds.get(stamp)
                removed = len(keypoint_cloud.decode(sky)) if sky is not None else 0
                where = ""
                for name, store in (("overlay", overlays), ("mask", masks),
                                    ("masked", masked)):
                    if stamp in store:
                        path = out_dir / f"{name}_{i:02d}.png"
                        cv2.imwrite(str(path), image_conversion.image_to_array(store[stamp]))
                        where += f", {name} {path}"
                print(f"frame {i}: kept {kept}, removed {removed} (sky){where}")
                total_kept += kept
                total_removed += removed
            returned = sum(t in clouds for t in stamps)
            print(f"{returned} of {frames} frames processed by the live node: "
                  f"{total_kept} keypoints kept, {total_removed} removed as sky. Overlays: "
                  "sky keypoints blue, kept red; masks: 255 = usable, 0 = sky or outside the "
                  "lens; masked: sky and outside smoothly filled.")
            return 0 if returned == frames else 1
        finally:
            executor.shutdown()
            listener.destroy_node()
            rclpy.try_shutdown()
            node.terminate()
            node.wait(10)
