"""The auto field of view of one camera from several of its frames, not only the first.

One frame can mislead the detector: glare on the lens barrel of an all-sky imager grows its
circle, and dark corners of a car camera's frame read as a lens border
(``benchmarks/fov_consistency.py`` counts both on shared/data). A node keeps its camera's
field of view for the whole run, so a first frame like that would decide every frame after it.
The first frame's detection is used at once; the detector then runs again on a frame every
``VOTE_EVERY`` frames of that size until ``VOTES`` detections are in, and from then on the kind
most of them found (whole frame, one circle, two circles) is used, with the median of their
circles. Counted in frames, not seconds, so that a bag processed offline gives the same result
every time.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from sky_filter_ros.filter.fov import Circle, FieldOfView

VOTES = 9  # detections per frame size, the first frame's included
VOTE_EVERY = 30  # frames between detections (a second at 30 Hz)
UNCERTAIN_PX = 4.0  # detections whose circles differ by more than this disagree
_CIRCLE = ("center_x", "center_y", "radius")


def consensus(detections: list[FieldOfView]) -> FieldOfView:
    """The kind most detections found (ties: the earliest's), with their median circles."""
    counts = Counter(len(d.circles) for d in detections)
    top = max(counts.values())
    n_circles = next(len(d.circles) for d in detections if counts[len(d.circles)] == top)
    agreeing = [d for d in detections if len(d.circles) == n_circles]
    circles = tuple(
        Circle(*(float(np.median([getattr(d.circles[i], a) for d in agreeing])) for a in _CIRCLE))
        for i in range(n_circles))
    first = detections[0]
    return FieldOfView(first.width, first.height, circles, first.margin)


def disagreement(detections: list[FieldOfView], settled: FieldOfView) -> str:
    """Why these detections make the auto field of view uncertain, or "" when they agree."""
    kinds = Counter(d.kind for d in detections)
    if len(kinds) > 1:
        return ", ".join(f"{n} x {kind}" for kind, n in kinds.most_common())
    spread = max((abs(getattr(c, a) - getattr(s, a))
                  for d in detections for c, s in zip(d.circles, settled.circles, strict=True)
                  for a in _CIRCLE), default=0.0)
    if spread > UNCERTAIN_PX:
        return f"circles up to {spread:.0f} px from their median"
    return ""


@dataclass
class FovVote:
    """The auto field of view of one frame size while its detections come in."""

    current: FieldOfView
    votes: int = VOTES  # 1: nothing to vote on (a field of view set by hand)
    detections: list[FieldOfView] = field(default_factory=list)
    frames: int = 1  # frames of this size seen, the first included
    uncertain: str = ""  # set once settled, if the detections disagreed

    def __post_init__(self) -> None:
        self.detections.append(self.current)

    @property
    def settled(self) -> bool:
        return len(self.detections) >= self.votes

    def frames_until_detection(self) -> int | None:
        """How many frames of this size come before the next one detected on (0: the next),
        or None once settled: what lets a caller with frames in flight keep their order only
        where it matters."""
        return None if self.settled else -self.frames % VOTE_EVERY

    def wants_detection(self) -> bool:
        """Whether the frame about to be processed is one to detect on (counts it)."""
        due = self.frames_until_detection() == 0
        self.frames += 1
        return due

    def add(self, detection: FieldOfView) -> None:
        self.detections.append(detection)
        if self.settled:
            self.current = consensus(self.detections)
            self.uncertain = disagreement(self.detections, self.current)
