"""Fixtures: sample frames, the full data set, the node as a process, rclpy in the test process.

Importing ``helpers`` sets this run's DDS domain (localhost only) before anything starts rclpy.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers import NODE_NUMBERS, SHARED_DATA, NodeProcess, load_sample, sample_rows

#: a test that uses one of these talks over real DDS: it is marked ``dds`` (left out by --fast)
DDS_FIXTURES = {"start_node", "ros", "ros_executor"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if DDS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.dds)


@pytest.fixture(scope="session")
def fisheye_frames() -> list[tuple[np.ndarray, np.ndarray]]:
    """The committed upward fisheye samples with their sky masks."""
    out = []
    for row in sample_rows():
        if row["source"] == "fisheye_gnss_sky":
            image, sky, _ = load_sample(row)
            out.append((image, sky))
    return out


@pytest.fixture(scope="module")
def sky_filter():
    """The shipped model with default settings (a module's own: FoV caches stay apart)."""
    from sky_filter_ros.filter.pipeline import SkyFilter

    return SkyFilter.load()


@pytest.fixture(scope="session")
def tree_sample_store(tmp_path_factory) -> Path:
    """The committed samples extracted in the shipped models' label convention (tree), once
    for the session: the store that the studies of the training data (few-shot, the learning
    curve) read with the shipped model's recipe. Read only."""
    import subprocess

    from helpers import SAMPLES, console_script

    store = tmp_path_factory.mktemp("tree_store")
    run = subprocess.run([console_script("sky-filter-train"), "extract", str(SAMPLES), "--out",
                          str(store), "--label-convention", "tree", "--quiet", "--jobs", "1"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return store


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not (SHARED_DATA / "manifest.tsv").exists():
        pytest.skip(f"the full data set is not at {SHARED_DATA} (CI has it; see its README)")
    return SHARED_DATA


@pytest.fixture
def start_node():
    started: list[NodeProcess] = []

    def start(args: list[str] | None = None, ready: bool = True) -> NodeProcess:
        node = NodeProcess(args)
        started.append(node)
        if ready:
            assert node.wait_for_line("ready in"), f"node did not start:\n{node.output()}"
        return node

    yield start
    for node in started:
        node.stop()


@pytest.fixture(scope="session")
def ros_executor():
    """rclpy in the test process (Jazzy: init / shutdown by hand), spun in a background thread."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    executor = SingleThreadedExecutor()
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield executor
    executor.shutdown()
    rclpy.try_shutdown()
    thread.join(timeout=2)


@pytest.fixture
def ros(ros_executor):
    """A test's own node: its subscriptions, publishers and clients end with the test.

    A reliable subscription left over from an earlier test would still take (and keep) every
    message the node under test publishes, and slow the node's writer down.
    """
    import rclpy

    node = rclpy.create_node(f"sky_filter_test_{os.getpid()}_{next(NODE_NUMBERS)}")
    ros_executor.add_node(node)
    yield node
    ros_executor.remove_node(node)
    node.destroy_node()
