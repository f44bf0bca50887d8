"""Frames lost before the node or missing from a recording, told by the stamps of the others
(without DDS; over DDS in test_node.py, in a bag in test_bag.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sky_filter_ros.ros.node_stats import NodeStats
from sky_filter_ros.ros.stamp_gaps import StampGaps

PERIOD_NS = 33_333_333  # a 30 Hz camera


def stamps(frames, jitter_ms: float = 0.0, seed: int = 0) -> list[int]:
    """The stamps of these frame numbers of a 30 Hz camera, with uniform jitter."""
    rng = np.random.default_rng(seed)
    return [int(k * PERIOD_NS + rng.uniform(-jitter_ms, jitter_ms) * 1e6) for k in frames]


def missed(sequence: list[int]) -> int:
    gaps = StampGaps()
    return sum(gaps.add(s) for s in sequence)


@pytest.mark.parametrize("jitter_ms", [0.0, 3.0, 6.0])
def test_lost_frames_are_counted_exactly(jitter_ms):
    lost = {15, 20, 21, 40, 41, 42, 77}
    arrived = [k for k in range(100) if k not in lost]
    assert missed(stamps(arrived, jitter_ms)) == len(lost)
    assert missed(stamps(range(100), jitter_ms)) == 0


def test_resent_frames_replays_and_pauses_are_no_loss():
    regular = stamps(range(30))
    resent = [s for s in regular for _ in range(3)]  # the same frame sent again
    assert missed(resent) == 0
    replayed = regular + regular  # a bag in a loop: the stamps go back and start over
    assert missed(replayed) == 0
    paused = regular + [s + 3 * 10**9 for s in stamps(range(30, 60))]  # a 3 s pause
    assert missed(paused) == 0


def test_most_frames_lost_at_random_is_seen():
    """A camera driver without the Fast DDS profile: four frames in five never arrive."""
    rng = np.random.default_rng(1)
    arrived = [k for k in range(3000) if k < 12 or rng.random() < 0.2]
    gaps = StampGaps()
    found = sum(gaps.add(s) for s in stamps(arrived, 2.0))
    assert found == pytest.approx(3000 - len(arrived), rel=0.05)
    assert gaps.recent_share() == pytest.approx(0.8, abs=0.08)


def test_node_stats_report_the_missed_frames():
    stats = NodeStats()
    assert stats.snapshot().counts["missed_upstream"] == 0
    for s in stamps([k for k in range(40) if k != 30]):
        stats.arrived(s)
    snap = stats.snapshot()
    assert snap.counts["missed_upstream"] == 1 and snap.counts["received"] == 39
    assert snap.missed_share == pytest.approx(1 / 39)


def test_a_camera_slowing_down_reads_as_loss_only_until_the_window_knows_its_rate():
    """A USB camera halving its rate in the dark: each long step counts as a frame missing
    until the window has seen the new period, and none after."""
    fast = stamps(range(100))
    slow = [fast[-1] + 2 * PERIOD_NS * (k + 1) for k in range(300)]
    gaps = StampGaps()
    during = [gaps.add(s) for s in fast + slow]
    assert sum(during[:100]) == 0
    assert 0 < sum(during[100:]) <= 100  # the window's length
    assert sum(during[-150:]) == 0 and gaps.recent_share() == 0.0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(1, 10**9), min_size=StampGaps.MIN_STEPS, max_size=100))
def test_the_period_is_numpys_decile_rule_exactly(steps):
    """The sorted-list period (cheap on the executor thread) is the median of the steps up to
    1.5 times their np.percentile decile, as numpy computes it."""
    gaps = StampGaps()
    gaps._steps.extend(steps)
    a = np.asarray(steps)
    assert gaps._period() == float(np.median(a[a <= 1.5 * np.percentile(a, 10)]))
