"""The node's counters and timings, shared by its worker thread and its diagnostics timer.

Every change and every read goes through one lock: the worker adds a ``dropped_<kind>`` key the
first time a frame of a new kind is refused, while the timer on the executor thread reports all
keys; iterating a dict that another thread grows raises "dictionary changed size during
iteration", which would end ``rclpy.spin`` and the node. Readers get a snapshot, never the live
containers.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from sky_filter_ros.ros.stamp_gaps import StampGaps

DROPPED_PREFIX = "dropped_"
BACKLOG = "dropped_backlog"
MISSED = "missed_upstream"


@dataclass(frozen=True)
class StatsSnapshot:
    """A consistent copy of the statistics at one moment."""

    counts: dict[str, int]
    times_ms: tuple[float, ...]
    rate_hz: float
    last_kept: int
    last_removed: int
    last_fov: str  # the field of view of the last processed frame, as FieldOfView.describe()
    missed_share: float  # of the camera's recent frames, the share that never arrived
    #: of the recent frames' keypoints, the share removed as sky (NaN before any): what a
    #: robot's monitor watches for harm, since on most cameras sky is rare
    removed_share: float = float("nan")
    #: the share of the last mask's pixels not usable (sky or outside the view); NaN: none yet
    last_mask_share: float = float("nan")

    @property
    def dropped_total(self) -> int:
        return sum(v for k, v in self.counts.items() if k.startswith(DROPPED_PREFIX))

    @property
    def bad_frames(self) -> bool:
        """Whether any frame was refused for being bad (a backlog drop is load, not a fault)."""
        return any(k.startswith(DROPPED_PREFIX) and k != BACKLOG and v
                   for k, v in self.counts.items())

    def time_percentile(self, q: float) -> float:
        return float(np.percentile(self.times_ms, q)) if self.times_ms else 0.0


class NodeStats:
    """Thread-safe counters, recent processing times and rate of the processed frames."""

    def __init__(self, window: int = 300) -> None:
        self._lock = threading.Lock()
        # present from the start so a monitor sees "processed: 0", not a key that appears later
        self._counts: Counter[str] = Counter(processed=0, kept_total=0, removed_total=0,
                                             **{MISSED: 0})
        self._gaps = StampGaps()
        self._times_ms: deque[float] = deque(maxlen=window)
        self._stamps: deque[float] = deque(maxlen=window)
        self._last_kept = self._last_removed = 0
        self._last_fov = ""
        self._recent: deque[tuple[int, int]] = deque(maxlen=window)  # (kept, removed)
        self._last_mask_share = float("nan")

    def add(self, key: str, n: int = 1) -> int:
        """Add ``n`` to a counter; returns its new value."""
        with self._lock:
            self._counts[key] += n
            return self._counts[key]

    def count(self, key: str) -> int:
        """One counter's value now (0 before it was first added to)."""
        with self._lock:
            return self._counts[key]

    def arrived(self, stamp_ns: int) -> None:
        """Count a frame received, and the frames its stamp says went missing before it."""
        with self._lock:
            self._counts["received"] += 1
            self._counts[MISSED] += self._gaps.add(stamp_ns)

    def dropped(self, kind: str) -> int:
        """Count one frame dropped for ``kind``; returns how many so far."""
        return self.add(DROPPED_PREFIX + kind)

    def frame_done(self, ms: float, kept: int, removed: int, fov: str = "",
                   with_keypoints: bool = True, mask_share: float | None = None) -> None:
        """One frame processed; ``with_keypoints=False``: by the mask route, which classifies
        no keypoint (counted in ``mask_only_frames``; the keypoint figures stay the last
        keypoint frame's)."""
        with self._lock:
            self._counts["processed"] += 1
            self._times_ms.append(ms)
            self._stamps.append(time.monotonic())
            self._last_fov = fov
            if mask_share is not None:
                self._last_mask_share = mask_share
            if not with_keypoints:
                self._counts["mask_only_frames"] += 1
                return
            self._counts["kept_total"] += kept
            self._counts["removed_total"] += removed
            self._last_kept, self._last_removed = kept, removed
            self._recent.append((kept, removed))

    def snapshot(self) -> StatsSnapshot:
        with self._lock:
            stamps = tuple(self._stamps)
            rate = 0.0
            if len(stamps) >= 2 and stamps[-1] > stamps[0]:
                rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
            kept = sum(k for k, _ in self._recent)
            removed = sum(r for _, r in self._recent)
            share = removed / (kept + removed) if kept + removed else float("nan")
            return StatsSnapshot(dict(self._counts), tuple(self._times_ms), rate,
                                 self._last_kept, self._last_removed, self._last_fov,
                                 self._gaps.recent_share(), share, self._last_mask_share)
