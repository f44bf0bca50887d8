"""What the benchmarks of the live node share: a process's CPU time and memory from /proc, and
a test-side node spun in a background thread. No side effects at import (each benchmark sets
its own DDS domain first)."""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (every thread), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu_seconds(pid: int) -> dict[str, float]:
    """User + system CPU time so far of each thread of a process, grouped by its job: the
    main thread (a node's executor), DDS's own threads (named ``dds.*`` by Fast DDS) and the
    process's other threads (a node's worker and OpenCV's pool). Threads gone are not counted."""
    out = {"main": 0.0, "dds": 0.0, "other": 0.0}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        kind = "main" if task.name == str(pid) else "dds" if name.startswith("dds.") else "other"
        out[kind] += (int(fields[11]) + int(fields[12])) / tick
    return out


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MB (NaN when /proc does not say)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def spin_in_background(node: Any) -> tuple[Any, threading.Thread]:
    """(executor, thread) spinning ``node``; ``executor.shutdown()`` then ``thread.join()``
    end it."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    return executor, thread
