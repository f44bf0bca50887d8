"""What a bare rclpy receiver of 1280x966 colour frames costs a frame, by executor.

    .venv/bin/python benchmarks/bench_executor.py [--seconds 10] [--rate 30] [--rounds 2]

The node's routes all pay this floor (docs/speed.md). Two ways it might be cut: rclpy's C++
``EventsExecutor`` (``rclpy.experimental``, in Jazzy's rclpy 7.1.6), which might cut the Python
wait-set work of the default ``SingleThreadedExecutor``; and a subscription that takes the
serialized bytes (``raw=True``, kind ``raw``), which skips building the Python message (the
node would then read the pixels from the CDR bytes). Each receiver runs in its own process
on a private domain with the Fast DDS profile; this process publishes the frames of every
source (as ``benchmarks/bench_routes.py``) and reads the receiver's CPU time from /proc.
Rounds alternate the kinds (``raw``: the SingleThreadedExecutor, bytes taken). Also checked:
whether the receiver stops on SIGTERM within 5 s.
"""

from __future__ import annotations

import argparse
import array
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
# importing bench_routes applies its private domain, localhost discovery and the Fast DDS
# profile to this process's environment, which the receivers inherit

import rclpy  # noqa: E402
from bench_routes import frames_of  # noqa: E402
from node_process import cpu_seconds, spin_in_background  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

RECEIVER = """
import sys
from sky_filter_ros import process_memory
process_memory.reuse_frame_buffers()
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
rclpy.init()
node = rclpy.create_node("receiver")
node.create_subscription(Image, "image", lambda msg: None, qos_profile_sensor_data,
                         raw=sys.argv[1] == "raw")
if sys.argv[1] == "events":
    from rclpy.experimental.events_executor import EventsExecutor
    executor = EventsExecutor()
else:
    executor = SingleThreadedExecutor()
executor.add_node(node)
print("ready", flush=True)
try:
    executor.spin()
except Exception:
    pass
"""


def measure(kind: str, msgs: list[Image], seconds: float, rate: float) -> tuple[float, bool]:
    """CPU ms a frame of one receiver, and whether it stopped on SIGTERM."""
    proc = subprocess.Popen([sys.executable, "-c", RECEIVER, kind], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    proc.stdout.readline()
    node = rclpy.create_node(f"publisher_{kind}")
    pub = node.create_publisher(Image, "image", qos_profile_sensor_data)
    executor, thread = spin_in_background(node)
    while pub.get_subscription_count() == 0:
        time.sleep(0.05)
    for m in msgs[:5]:
        pub.publish(m)
        time.sleep(0.1)
    time.sleep(1.0)
    c0, sent, t0 = cpu_seconds(proc.pid), 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        pub.publish(msgs[sent % len(msgs)])
        sent += 1
        time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))
    time.sleep(1.0)
    cpu = cpu_seconds(proc.pid) - c0
    proc.terminate()
    try:
        proc.wait(5)
        stopped = True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        stopped = False
    executor.shutdown()
    thread.join(5)
    node.destroy_node()
    return cpu * 1e3 / sent, stopped


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    frames = frames_of(ROOT.parent / "shared" / "data")
    msgs = [Image(height=image.shape[0], width=image.shape[1], encoding="bgr8",
                  step=image.shape[1] * 3, data=array.array("B", image.tobytes()))
            for _, image in frames]
    rclpy.init()
    try:
        for r in range(args.rounds):
            for kind in ("single", "events", "raw"):
                ms, stopped = measure(kind, msgs, args.seconds, args.rate)
                print(f"round {r + 1} {kind:6s} executor: {ms:5.2f} ms CPU a frame at "
                      f"{args.rate:g} Hz; {'stopped' if stopped else 'did not stop'} on "
                      f"SIGTERM", flush=True)
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
