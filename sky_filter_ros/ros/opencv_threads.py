"""How many OpenCV threads the node's worker runs each frame with (``opencv_threads``).

Why one thread first, everywhere: OpenCV's pool (a thread per core) shortens a frame's ORB
pass, but its threads wait for each other and compete with the vSLAM stack beside the node for
the same cores. Measured through the live node on two cores (``benchmarks/bench_routes.py``
with and without ``--opencv-threads 1``, docs/speed.md), one thread cost less CPU a frame on
every route, keypoints included, and answered as many frames at 30 Hz or more. Where one
thread cannot keep up with the camera (a slower core, a larger frame), the worker falls behind
and newer frames replace the one waiting (counted as ``dropped_backlog``): then, and only on
the keypoint route, ``0`` (auto) turns to OpenCV's pool for the rest of the run. The mask
routes stay on one thread: their passes work on quarter-size and cell maps, too small to gain
from a pool.

Plain Python, no rclpy: the node feeds it its counters after each frame.
"""

from __future__ import annotations

#: threads on the mask routes at auto
MASK_ROUTE_THREADS = 1
#: ``cv2.setNumThreads``'s argument for OpenCV's default pool (a thread per core)
POOL = -1
#: frames received per window of the behind-the-camera check
WINDOW = 30
#: a window is behind when at least this share of its frames was dropped as backlog
BEHIND_SHARE = 0.1
#: consecutive windows behind before auto turns to the pool: a start-up hiccup (the first
#: frames' field-of-view detections) fills at most one
WINDOWS_BEHIND = 2


class OpenCvThreads:
    """The thread count for each frame, from ``opencv_threads`` and, at 0 (auto), whether one
    thread has kept up with the camera on the keypoint route so far."""

    def __init__(self, setting: int) -> None:
        """``setting``: the ``opencv_threads`` parameter (0 = auto, else that many)."""
        self.setting = setting
        #: why auto turned to OpenCV's pool ("" while it has not)
        self.pool_reason = ""
        self._base: tuple[int, int] | None = None  # (received, backlog) at the window's start
        self._behind = 0  # consecutive windows behind

    def count(self, with_keypoints: bool) -> int:
        """``cv2.setNumThreads``'s argument for a frame of this route."""
        if self.setting > 0:
            return self.setting
        if with_keypoints and self.pool_reason:
            return POOL
        return MASK_ROUTE_THREADS

    def frame_done(self, with_keypoints: bool, received: int, backlog: int) -> str:
        """After each frame: the node's counts so far of frames received and dropped as
        backlog. Returns why auto turns to the pool from the next frame on, once, else "".

        Only frames of the keypoint route on one thread at auto are judged; a frame of
        another route starts the windows afresh."""
        if self.setting > 0 or self.pool_reason or not with_keypoints:
            self._base, self._behind = None, 0
            return ""
        if self._base is None:
            self._base = (received, backlog)
            return ""
        arrived, dropped = received - self._base[0], backlog - self._base[1]
        if arrived < WINDOW:
            return ""
        self._base = (received, backlog)
        self._behind = self._behind + 1 if dropped >= BEHIND_SHARE * arrived else 0
        if self._behind < WINDOWS_BEHIND:
            return ""
        self.pool_reason = (f"one OpenCV thread fell behind the camera on the keypoint route "
                            f"({dropped} of the last {arrived} frames dropped as backlog)")
        return self.pool_reason
