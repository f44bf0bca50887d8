"""Helpers the tests share (fixtures live in conftest.py): paths, sample frames, the node as a
process of its own, resident memory."""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.ros import local_dds

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
SHARED_DATA = ROOT.parent / "shared" / "data"
# one domain per test run, so parallel runs and other DDS users on this machine do not meet
DOMAIN_ID = int(os.environ.get("SKY_FILTER_TEST_DOMAIN", 100 + os.getpid() % 100))
local_dds.apply(DOMAIN_ID)
NODE_NUMBERS = itertools.count()


def sample_rows() -> list[dict[str, str]]:
    lines = (SAMPLES / "manifest.tsv").read_text().splitlines()
    header = lines[0].split("\t")
    return [dict(zip(header, line.split("\t"), strict=False)) for line in lines[1:]]


def load_sample(row: dict[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    image = cv2.imread(str(SAMPLES / row["image"]))
    sky = cv2.imread(str(SAMPLES / row["sky_mask"]), cv2.IMREAD_GRAYSCALE) > 127
    void = None
    if row.get("void_mask"):
        void = cv2.imread(str(SAMPLES / row["void_mask"]), cv2.IMREAD_GRAYSCALE) > 127
    return image, sky, void


def as_learnt(sky: np.ndarray, model_file) -> np.ndarray:
    """A sky mask in the label convention the model was trained in (recorded in its file)."""
    from sky_filter_training.evaluation.labels import tree_convention

    return tree_convention(sky) if model_file.label_convention == "tree" else sky


#: the studies' command (research/ is never installed: it runs from the source tree)
RESEARCH = [sys.executable, str(ROOT / "research")]


def console_script(name: str) -> str:
    """A console script of this environment (the venv's bin/ beside sys.executable)."""
    candidate = Path(sys.executable).parent / name
    found = str(candidate) if candidate.exists() else shutil.which(name)
    if not found:
        raise RuntimeError(f"console script {name} is not installed: run scripts/setup.sh")
    return found


class NodeProcess:
    """sky_filter_node started as its own process on this run's domain; output kept for asserts."""

    def __init__(self, args: list[str] | None = None, env: dict[str, str] | None = None) -> None:
        cmd = [console_script("sky_filter_node"), "--ros-args", "-r", "__ns:=/test", *(args or [])]
        self.proc = subprocess.Popen(cmd, env=local_dds.environment(DOMAIN_ID, env),
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for_line(self, text: str, timeout: float = 20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in line for line in self.lines):
                return True
            if self.proc.poll() is not None:
                time.sleep(0.2)
                return any(text in line for line in self.lines)
            time.sleep(0.05)
        return False

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=2)
        return self.proc.returncode




def rss_mb(pid: str | int = "self") -> float:
    """Resident memory of a process, MB (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def growth_beside_steps(trace: dict[int, float], after: int, steps: int = 2) -> float:
    """Resident memory growth, MB, from frame ``after`` to the end of ``trace`` (frame -> MB),
    less its ``steps`` largest rises between successive samples.

    Allocator arenas and DDS history grow in single steps of several MB until they reach their
    working size, at no fixed frame (an end-minus-middle bound failed once on a step landing
    late), and memory swings up and down by a frame buffer from sample to sample; neither is a
    leak, and taking out the largest rises takes out both. A leak raises every interval, so
    what is left grows with the run.
    """
    frames = sorted(i for i in trace if i >= after)
    rises = sorted(trace[b] - trace[a] for a, b in zip(frames[:-1], frames[1:], strict=True))
    if len(rises) <= 2 * steps:
        raise ValueError(f"too few samples after frame {after} to tell a trend: {trace}")
    return trace[frames[-1]] - trace[frames[0]] - sum(max(r, 0.0) for r in rises[-steps:])


def bt601(bgr: np.ndarray) -> np.ndarray:
    """Y, U, V planes (float, HxWx3) of a BGR image in BT.601 limited range, as cameras send it
    (Y 16-235, chroma 16-240 around 128)."""
    b, g, r = (bgr[..., i].astype(np.float64) for i in range(3))
    y = 16.0 + 0.257 * r + 0.504 * g + 0.098 * b
    u = 128.0 - 0.148 * r - 0.291 * g + 0.439 * b
    v = 128.0 + 0.439 * r - 0.368 * g - 0.071 * b
    return np.stack([y, u, v], axis=-1)


def yuv_layout(bgr: np.ndarray, encoding: str) -> np.ndarray:
    """``bgr`` in the pixel layout of a YUV encoding (uyvy / yuyv and their old names, nv21),
    chroma averaged over the pixels that share it, as ``array_to_image_fields`` takes it."""
    yuv = bt601(bgr)
    height, width = bgr.shape[:2]
    luma = np.rint(yuv[..., 0]).astype(np.uint8)
    if encoding == "nv21":
        chroma = yuv[..., 1:].reshape(height // 2, 2, width // 2, 2, 2).mean(axis=(1, 3))
        vu = np.rint(chroma[..., ::-1]).astype(np.uint8).reshape(height // 2, width)
        return np.vstack([luma, vu])
    chroma = np.rint(yuv[..., 1:].reshape(height, width // 2, 2, 2).mean(axis=2))
    u, v = chroma[..., 0].astype(np.uint8), chroma[..., 1].astype(np.uint8)
    packed = np.empty((height, width // 2, 4), np.uint8)
    pairs = luma.reshape(height, width // 2, 2)
    order = (u, pairs[..., 0], v, pairs[..., 1]) if encoding in ("uyvy", "yuv422") else \
        (pairs[..., 0], u, pairs[..., 1], v)
    for i, plane in enumerate(order):
        packed[..., i] = plane
    return packed.reshape(height, width, 2)


#: per source of :func:`study_store`, two images of (sky, non-sky) keypoints each
STUDY_COUNTS = {"a": (30, 50), "b": (40, 80), "c": (50, 45), "d": (60, 100)}


def study_store(inverted: tuple[str, ...] = ()):
    """A sample store for the studies of the training data (learning curve, forest size): two
    images per source of STUDY_COUNTS, each its own group; the one feature is the label (its
    opposite in ``inverted``), so a forest fitted on any source is exact on every source but an
    inverted one."""
    from sky_filter_training import samples

    labels, images, features, ids, sources, groups = [], [], [], [], [], []
    for source, (sky, ground) in STUDY_COUNTS.items():
        for copy in range(2):
            label = np.r_[np.ones(sky, bool), np.zeros(ground, bool)]
            labels.append(label)
            features.append(~label if source in inverted else label)
            images.append(np.full(len(label), len(ids), np.int32))
            ids.append(f"{source}/{copy}")
            sources.append(source)
            groups.append(f"{source}/{copy}")
    label = np.concatenate(labels)
    n = len(label)
    return samples.Samples(np.concatenate(features).astype(np.float32)[:, None], label,
                           np.zeros(n, np.float32), np.zeros(n, np.float32),
                           np.concatenate(images), ids, sources, groups, ["" for _ in ids])


def enclosed_bright_region_frame() -> np.ndarray:
    """A 640x480 frame without a lens circle: textured ground, a flat pale sky along the top,
    and the same flat pale colour in a region enclosed by the ground (what a sunlit wall or a
    window is to the cell forest), which the mask's reach rule leaves usable by default."""
    rng = np.random.default_rng(5)
    image = cv2.GaussianBlur(rng.integers(40, 140, (480, 640, 3), dtype=np.uint8), (3, 3), 0)
    image[:96] = (235, 205, 180)
    image[200:300, 250:400] = (235, 205, 180)
    return image
