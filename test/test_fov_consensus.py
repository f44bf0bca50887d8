"""The auto field of view settled by a vote over several frames of one camera, without DDS."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import load_sample, sample_rows

from sky_filter_ros.filter import fov_consensus
from sky_filter_ros.filter.fov import Circle, FieldOfView, FovSettings, detect_fov
from sky_filter_ros.filter.fov_consensus import VOTE_EVERY, VOTES, consensus, disagreement
from sky_filter_ros.filter.pipeline import SkyFilter

SETTLES_AT = VOTE_EVERY * (VOTES - 1)  # the 0-based frame whose detection completes the vote


@pytest.fixture(scope="module")
def allsky() -> dict[str, np.ndarray]:
    """The committed all-sky frames: 001 has glare on the lens barrel, 051 does not."""
    return {row["stem"][-3:]: load_sample(row)[0] for row in sample_rows()
            if row["source"] == "wsiseg_allsky"}


def test_glare_frame_gives_a_larger_circle(allsky):
    # what the vote is for: 001's circle is about 20 px larger than 051's
    glare, clear = detect_fov(allsky["001"]).circles[0], detect_fov(allsky["051"]).circles[0]
    assert glare.radius - clear.radius > 15


def test_consensus_takes_the_majority_kind_and_the_median_circle():
    a, b, c = Circle(100, 100, 90), Circle(104, 98, 92), Circle(130, 90, 120)
    ring = [FieldOfView(200, 200, (x,)) for x in (a, b, c)]
    assert consensus(ring).circles == (Circle(104, 98, 92),)
    assert consensus([FieldOfView(200, 200, (c,)), *[FieldOfView(200, 200)] * 2]).circles == ()
    # a tie goes to the kind the earliest detection found
    assert consensus([FieldOfView(200, 200), FieldOfView(200, 200, (a,))]).circles == ()
    dual = [FieldOfView(400, 200, (Circle(100, 100, 90 + i), Circle(300, 100, 91 + i)))
            for i in range(3)]
    assert consensus(dual).circles == (Circle(100, 100, 91), Circle(300, 100, 92))
    assert consensus(ring).margin == ring[0].margin


def test_disagreement_names_mixed_kinds_and_spread_circles():
    a = FieldOfView(200, 200, (Circle(100, 100, 90),))
    near = FieldOfView(200, 200, (Circle(102, 99, 93),))
    far = FieldOfView(200, 200, (Circle(100, 100, 110),))
    assert disagreement([a, near, a], a) == ""
    assert disagreement([a, far, a], a) == "circles up to 20 px from their median"
    assert disagreement([a, FieldOfView(200, 200), a], a) == "2 x circle, 1 x whole frame"


def test_a_glare_first_frame_is_outvoted(allsky):
    sky_filter = SkyFilter.load()
    first = sky_filter.field_of_view(allsky["001"])
    assert first == detect_fov(allsky["001"])  # used at once, as before the vote
    for i in range(1, SETTLES_AT):
        assert sky_filter.field_of_view(allsky["051"]) == first, i
        assert sky_filter.fov_uncertain(480, 450) == ""
    settled = sky_filter.field_of_view(allsky["051"])
    assert settled.circles == detect_fov(allsky["051"]).circles  # 8 of 9 votes
    glare, clear = first.circles[0], settled.circles[0]
    spread = max(abs(glare.center_x - clear.center_x), abs(glare.center_y - clear.center_y),
                 abs(glare.radius - clear.radius))
    assert sky_filter.fov_uncertain(480, 450) == f"circles up to {spread:.0f} px from their median"
    assert sky_filter.process(allsky["001"]).fov == settled  # no more detections
    assert sky_filter.field_of_view(allsky["001"]) == settled
    # a copy with the same settings shares the vote; other settings start anew
    assert sky_filter.reconfigure(sky_threshold=0.6).field_of_view(allsky["051"]) == settled
    assert sky_filter.reconfigure(fov=FovSettings(margin=4)).field_of_view(
        allsky["051"]).margin == 4


def test_agreeing_frames_settle_without_doubt(allsky):
    sky_filter = SkyFilter.load()
    for _ in range(SETTLES_AT + 1):
        sky_filter.field_of_view(allsky["051"])
    assert sky_filter.field_of_view(allsky["051"]) == detect_fov(allsky["051"])
    assert sky_filter.fov_uncertain(480, 450) == ""


def test_a_field_of_view_set_by_hand_is_never_detected(allsky, monkeypatch):
    sky_filter = SkyFilter.load(fov=FovSettings(mode="circle", center_x=240, center_y=225,
                                                radius=229))
    calls = []
    monkeypatch.setattr(fov_consensus.FovVote, "add", lambda self, d: calls.append(d))
    for _ in range(SETTLES_AT + 1):
        fov = sky_filter.field_of_view(allsky["001"])
    assert fov.circles == (Circle(240, 225, 229),) and calls == []
