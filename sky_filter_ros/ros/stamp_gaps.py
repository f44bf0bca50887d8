"""Frames a camera sent that never arrived, told by the timestamps of those that did: for the
node's diagnostics (frames lost on their way to it) and for ``bag process`` (frames a recording
lacks)."""

from __future__ import annotations

import bisect
from collections import deque


class StampGaps:
    """Frames the camera sent that never arrived (at the node, or in a recording), estimated
    from the stamps of those that did.

    Why: a frame lost between the camera driver and the node (from a camera driver without the
    Fast DDS profile, 5-20% of 1280x966 frames at 30 Hz arrived here: docs/robot-setup.md)
    never reaches a callback, so no counter of the node's can see it; the stamps of the frames
    that do arrive can. The camera's period is read off the shortest recent steps between
    stamps (a step of one period is the commonest unless most frames are lost:
    :meth:`_period`), and a step of k periods stands for k - 1 frames missing. Not counted: a
    repeated stamp (a frame sent again), a stamp that goes back (a bag replayed in a loop, a
    restarted driver: the stream starts over) and a step longer than PAUSE_S (a paused
    stream, not a loss); nor a loss in a fixed pattern (every other frame, always), which
    looks like a slower camera. The other way round, a camera whose frame rate drops (a USB
    camera lengthening its exposure in the dark) reads as losing frames until the window has
    seen its new period (up to ``window`` steps).
    """

    PAUSE_S = 1.0
    MIN_STEPS = 10  # steps seen before the period is trusted

    def __init__(self, window: int = 100) -> None:
        self._steps: deque[int] = deque(maxlen=window)  # ns
        self._missing: deque[int] = deque(maxlen=window)  # frames missing before each step
        self._last: int | None = None

    def add(self, stamp_ns: int) -> int:
        """Take the next arrived frame's stamp; the frames found missing before it."""
        last, self._last = self._last, stamp_ns
        if last is None or stamp_ns == last:
            return 0
        step = stamp_ns - last
        if step < 0 or step > self.PAUSE_S * 1e9:
            return 0
        self._steps.append(step)
        if len(self._steps) < self.MIN_STEPS:
            self._missing.append(0)
            return 0
        missing = max(int(round(step / self._period())) - 1, 0)
        self._missing.append(missing)
        return missing

    def _period(self) -> float:
        """The camera's period: the median of the recent steps of about one period (those up to
        1.5 times the lower decile), so that jitter in the stamps does not shorten it.

        On a sorted list, not numpy: this runs on the executor thread for every frame, where
        np.percentile and np.median on 100 steps cost 0.2 ms with the GIL held, this 0.005 ms.
        The decile interpolates linearly between order statistics, as np.percentile does."""
        steps = sorted(self._steps)
        at = 0.1 * (len(steps) - 1)
        low = int(at)
        high = min(low + 1, len(steps) - 1)
        decile = steps[low] + (steps[high] - steps[low]) * (at - low)
        near = steps[:bisect.bisect_right(steps, 1.5 * decile)]
        middle = len(near) // 2
        return float(near[middle] if len(near) % 2 else (near[middle - 1] + near[middle]) / 2)

    def recent_share(self) -> float:
        """The share of the camera's recent frames that did not arrive (0 before any step)."""
        missing = sum(self._missing)
        return missing / (missing + len(self._missing)) if self._missing else 0.0
