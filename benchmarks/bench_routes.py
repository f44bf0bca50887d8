"""What each output route costs in the live node over DDS, as a ratio to ORB alone.

    .venv/bin/python benchmarks/bench_routes.py [--data ../shared/data] [--seconds 12]
        [--rates 10 30] [--routes receive_only mask image_masked keypoints all]
        [--opencv-threads N] [--allocator node|default] [--out FILE.json]

Most vSLAM stacks detect their own features and read only ``~/mask`` or ``~/image_masked``;
the node computes only what its subscribers read (docs/speed.md). For each route (the topics
a consumer of that kind subscribes to) and each frame rate, this starts ``sky_filter_node`` as
its own process on a private domain with the Fast DDS profile, publishes real frames of every
source of ``--data`` (four per source, resized to 1280x966, colour) and measures:

- **node CPU per frame**: the node process's user + system time over the frames it processed
  (its own count, from /diagnostics), every thread; ``receive_only`` is the floor, a bare rclpy
  node that only takes each frame, which any Python node receiving these frames pays (with
  the node's allocator setting, ``sky_filter_ros.process_memory``);
- **latency**: from publishing a frame to receiving the route's output for it (matched by
  stamp), p50 and p95, on this process's clock;
- **by thread**: the same CPU time split into the main thread (rclpy's executor: taking each
  message), the node's other threads (its worker and OpenCV's pool) and Fast DDS's own
  threads;
- **ORB alone**: CPU time of ``ORB_create(2000).detectAndCompute`` on the same frames' grey
  planes, measured in this process just before and just after each node run, with the
  node's OpenCV threading (at the node's auto, both on one thread and on OpenCV's pool, and
  the ratio taken to the one the node ended the route on, from its /diagnostics); the ratio
  is to the mean of before and after. Why both: on a shared machine ORB
  alone drifts by half from one second to the next, and one measurement before a 12 s run
  gave two runs of the same route ratios 1.5x apart; both are printed, so the drift is seen.

Ratios are node CPU per frame over ORB CPU per frame. Without ``--data`` (no ``../shared``),
the committed samples stand in.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros import process_memory
from sky_filter_ros.ros import local_dds, sample_bag
from sky_filter_ros.ros.messages import image_conversion

DOMAIN = 100 + os.getpid() % 50
local_dds.apply(DOMAIN)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from node_process import (  # noqa: E402
    cpu_seconds,
    rss_mb,
    spin_in_background,
    thread_cpu_seconds,
)
from rclpy.qos import QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2  # noqa: E402

SIZE = (1280, 966)
#: what a consumer of each kind subscribes to
ROUTES = {
    "receive_only": [],
    "mask": [("~/mask", Image)],
    "image_masked": [("~/image_masked", Image)],
    "keypoints": [("~/keypoints", PointCloud2)],
    "all": [("~/mask", Image), ("~/image_masked", Image), ("~/keypoints", PointCloud2)],
}


def frames_of(data: Path | None, per_source: int = 4) -> list[tuple[str, np.ndarray]]:
    """(source, 1280x966 BGR) frames: ``per_source`` of every source folder of ``data``."""
    out = []
    if data is not None and data.is_dir():
        for source in sorted(p for p in data.iterdir() if (p / "images").is_dir()):
            paths = sorted((source / "images").iterdir())
            for path in paths[:: max(len(paths) // per_source, 1)][:per_source]:
                image = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if image is not None:
                    out.append((source.name, cv2.resize(image, SIZE, interpolation=cv2.INTER_AREA)))
    if not out:
        out = [("samples", cv2.resize(im, SIZE)) for _, im, _ in sample_bag.sample_images()]
    return out


def orb_cpu_ms(frames: list[tuple[str, np.ndarray]], repeats: int = 2,
               threads: int | None = None) -> float:
    """CPU ms per frame of ORB alone (2000 features) on the frames' grey planes; ``threads``:
    OpenCV's thread count for it (None: as the process has it)."""
    if threads is not None:
        kept = cv2.getNumThreads()
        cv2.setNumThreads(threads)
        try:
            return orb_cpu_ms(frames, repeats)
        finally:
            cv2.setNumThreads(kept)
    orb = cv2.ORB_create(2000)
    greys = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for _, im in frames]
    orb.detectAndCompute(greys[0], None)
    start = resource.getrusage(resource.RUSAGE_SELF)
    for _ in range(repeats):
        for g in greys:
            orb.detectAndCompute(g, None)
    end = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (end.ru_utime - start.ru_utime) + (end.ru_stime - start.ru_stime)
    return cpu * 1e3 / (repeats * len(greys))


class Receiver:
    """Arrival times of one route's outputs, by the stamp of the frame they answer."""

    def __init__(self) -> None:
        self.arrived: dict[int, float] = {}
        self._lock = threading.Lock()

    def __call__(self, msg) -> None:
        now = time.monotonic()
        key = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        with self._lock:
            self.arrived.setdefault(key, now)


#: the floor: a bare rclpy node that only takes each frame (no processing, nothing published),
#: what any Python node receiving these frames over the same DDS pays; with the node's own
#: allocator setting (without it, glibc maps each frame's buffers afresh: 12 ms a frame here)
RECEIVE_ONLY = """
from sky_filter_ros import process_memory
process_memory.reuse_frame_buffers()
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
rclpy.init()
node = rclpy.create_node("sky_filter")
node.get_logger().info("ready in 0 ms")
node.create_subscription(Image, "image", lambda msg: None, qos_profile_sensor_data)
rclpy.spin(node)
"""


def run_route(route: str, rate: float, seconds: float, frames: list,
              node_bin: str, opencv_threads: int | None = None) -> dict[str, float]:
    env = local_dds.environment(DOMAIN)
    threads = [] if opencv_threads is None else ["-p", f"opencv_threads:={opencv_threads}"]
    command = ([sys.executable, "-c", RECEIVE_ONLY] if route == "receive_only" else
               [node_bin, "--ros-args", "-p", "publish_image_masked:=true", *threads])
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(x.rstrip()) for x in proc.stdout],
                     daemon=True).start()
    node = rclpy.create_node(f"bench_routes_{route}_{int(rate)}")
    pub = node.create_publisher(Image, "image", qos_profile_sensor_data)
    receivers = []
    for topic, kind in ROUTES[route]:
        r = Receiver()
        receivers.append(r)
        node.create_subscription(kind, "/sky_filter/" + topic[2:], r, QoSProfile(depth=50))
    diag: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    executor, spinner = spin_in_background(node)
    started = time.monotonic()
    while not any("ready in" in x for x in lines) and time.monotonic() - started < 60:
        time.sleep(0.02)
    while pub.get_subscription_count() == 0 and time.monotonic() - started < 60:
        time.sleep(0.05)
    messages = [image_conversion.fill_image(Image(), im, "bgr8") for _, im in frames]
    # warm-up: the field-of-view vote and the first frames' allocations are not the route
    for msg in messages[:5]:
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        time.sleep(0.2)
    time.sleep(2.0)

    def last_diagnostics() -> dict[str, str]:
        return {kv.key: kv.value for m in diag[-1:] for s in m.status for kv in s.values}

    def processed() -> int:
        return int(last_diagnostics().get("processed", 0))

    before_frames = processed()
    cpu_start = cpu_seconds(proc.pid)
    threads_start = thread_cpu_seconds(proc.pid)
    sent_at: dict[int, float] = {}
    sent, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        msg = messages[sent % len(messages)]
        msg.header.stamp = node.get_clock().now().to_msg()
        key = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        sent_at[key] = time.monotonic()
        pub.publish(msg)
        sent += 1
        time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))
    time.sleep(1.2)  # the last frames' outputs, and a diagnostics tick
    cpu = cpu_seconds(proc.pid) - cpu_start
    threads_end = thread_cpu_seconds(proc.pid)
    memory = rss_mb(proc.pid)
    # the bare receiver reports nothing: every frame sent counts as taken (shared memory on
    # one machine loses none at these rates)
    done = sent if route == "receive_only" else processed() - before_frames
    # the OpenCV threads the node ended on (auto: one, or the pool once one fell behind)
    final = last_diagnostics()
    latencies = []
    for key, t in sent_at.items():
        got = [r.arrived.get(key) for r in receivers]
        if got and all(g is not None for g in got):
            latencies.append((max(got) - t) * 1e3)  # type: ignore[type-var]
    proc.terminate()
    proc.wait(10)
    executor.shutdown()
    spinner.join(5)
    node.destroy_node()
    lat = np.array(latencies) if latencies else np.full(1, np.nan)
    return {"sent": sent, "processed": done, "answered": len(latencies),
            "node_cpu_ms_per_frame": cpu * 1e3 / max(done, 1),
            # where it goes: the executor (main) thread, the worker and OpenCV's pool, DDS
            **{f"{kind}_thread_cpu_ms_per_frame":
               (threads_end[kind] - threads_start[kind]) * 1e3 / max(done, 1)
               for kind in threads_end},
            "latency_ms_p50": float(np.percentile(lat, 50)),
            "latency_ms_p95": float(np.percentile(lat, 95)), "node_rss_mb": memory,
            "node_opencv_threads": int(final.get("opencv_threads", 1)),
            "node_opencv_threads_choice": final.get("opencv_threads_choice", "")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    root = Path(__file__).resolve().parent.parent
    parser.add_argument("--data", type=Path, default=root.parent / "shared" / "data")
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--rates", type=float, nargs="+", default=[10.0, 30.0])
    parser.add_argument("--routes", nargs="+", choices=list(ROUTES), default=list(ROUTES))
    parser.add_argument("--out", type=Path)
    parser.add_argument("--allocator", choices=("node", "default"), default="node",
                        help="default: glibc's allocator as it comes, in the node and the bare "
                        "receiver (SKY_FILTER_ALLOCATOR=default), to measure what the node's "
                        "buffer reuse buys")
    parser.add_argument("--opencv-threads", type=int, help="the node's opencv_threads (and ORB "
                        "alone's here); default: the node's auto, and ORB alone with the "
                        "threads the node ended each route on (one, or OpenCV's pool)")
    args = parser.parse_args(argv)
    if args.opencv_threads is not None:
        cv2.setNumThreads(args.opencv_threads)
    if args.allocator == "default":
        os.environ[process_memory.ENVIRONMENT] = "default"  # for the node processes too
    process_memory.reuse_frame_buffers()  # ORB alone as the node's process would run it
    frames = frames_of(args.data)
    sources = sorted({s for s, _ in frames})
    print(f"{len(frames)} frames of {SIZE[0]}x{SIZE[1]} from {', '.join(sources)}")
    node_bin = str(Path(sys.executable).parent / "sky_filter_node")
    rclpy.init()
    rows = []
    try:
        for rate in args.rates:
            for route in args.routes:
                # at auto, ORB alone both ways, before and after: the ratio is taken to ORB
                # with the threads the node ended on
                counts = [None] if args.opencv_threads is not None else [1, -1]
                before = {c: orb_cpu_ms(frames, threads=c) for c in counts}
                r = run_route(route, rate, args.seconds, frames, node_bin,
                              args.opencv_threads)
                after = {c: orb_cpu_ms(frames, threads=c) for c in counts}
                pool = r["node_opencv_threads"] != 1  # the bare receiver: one, as auto starts
                key = None if args.opencv_threads is not None else (-1 if pool else 1)
                orb = (before[key] + after[key]) / 2
                if key is not None:  # both, for the ratio either way
                    r.update(orb_one_thread_cpu_ms=(before[1] + after[1]) / 2,
                             orb_pool_cpu_ms=(before[-1] + after[-1]) / 2)
                r.update(route=route, rate_hz=rate, orb_cpu_ms_per_frame=orb,
                         orb_cpu_ms_before=before[key], orb_cpu_ms_after=after[key],
                         orb_threads="the threads set" if key is None else
                         ("OpenCV's pool" if key == -1 else "one thread"),
                         ratio_to_orb=r["node_cpu_ms_per_frame"] / orb)
                rows.append(r)
                print(f"{route:13s} {rate:4.0f} Hz: node {r['node_cpu_ms_per_frame']:6.1f} ms CPU "
                      f"a frame = {r['ratio_to_orb']:.2f}x ORB alone ({orb:.1f} ms: "
                      f"{before[key]:.1f} before, {after[key]:.1f} after); latency "
                      f"p50 {r['latency_ms_p50']:.1f} / p95 {r['latency_ms_p95']:.1f} ms; "
                      f"processed {r['processed']} of {r['sent']}, answered {r['answered']}; "
                      f"{r['node_rss_mb']:.0f} MB resident; threads: main "
                      f"{r['main_thread_cpu_ms_per_frame']:.1f}, worker and OpenCV "
                      f"{r['other_thread_cpu_ms_per_frame']:.1f}, DDS "
                      f"{r['dds_thread_cpu_ms_per_frame']:.1f} ms; ORB alone on "
                      f"{r['orb_threads']}; the node's OpenCV threads: "
                      f"{r['node_opencv_threads_choice'] or 'none (a bare receiver)'}"
                      + ("" if key is None else
                         f"; ORB alone {r['orb_one_thread_cpu_ms']:.1f} ms on one thread, "
                         f"{r['orb_pool_cpu_ms']:.1f} ms on the pool: ratios "
                         f"{r['node_cpu_ms_per_frame'] / r['orb_one_thread_cpu_ms']:.2f}x and "
                         f"{r['node_cpu_ms_per_frame'] / r['orb_pool_cpu_ms']:.2f}x"),
                      flush=True)
    finally:
        rclpy.try_shutdown()
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"frames": len(frames), "sources": sources,
                                        "opencv_threads": args.opencv_threads,
                                        "allocator": args.allocator,
                                        "size": list(SIZE), "cpu_count": os.cpu_count(),
                                        "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
