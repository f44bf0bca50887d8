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
