"""The process-wide allocator setting: applied once, and left alone when the environment
opts out (the node's own fault count over DDS is in test_node.py)."""

from __future__ import annotations

import os
import subprocess
import sys

CODE = """
from sky_filter_ros import process_memory
first = process_memory.reuse_frame_buffers()
assert process_memory.reuse_frame_buffers() == first  # once a process
print(first)
"""


def _outcome(**env: str) -> str:
    environment = {k: v for k, v in os.environ.items() if k != "SKY_FILTER_ALLOCATOR"}
    environment.update(env)
    return subprocess.run([sys.executable, "-c", CODE], env=environment, check=True,
                          capture_output=True, text=True).stdout.strip()


def test_frame_buffers_reused_unless_the_environment_says_default():
    assert _outcome() == "frame buffers up to 32 MB reused from the heap (glibc mallopt)"
    assert _outcome(SKY_FILTER_ALLOCATOR="default") == \
        "allocator unchanged (SKY_FILTER_ALLOCATOR=default)"
