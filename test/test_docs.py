"""The README documents every parameter and topic the node declares."""

from __future__ import annotations

from conftest import ROOT

from sky_filter_ros import parameters

README = (ROOT / "README.md").read_text()


def test_every_parameter_is_documented():
    for spec in parameters.SPECS:
        assert f"`{spec.name}`" in README or spec.name.rsplit(".", 1)[-1] in README, spec.name


def test_every_parameter_is_in_the_default_yaml_or_comes_from_the_model():
    values = parameters.read_yaml(ROOT / "config" / "sky_filter.yaml")
    assert set(values) | {"sky_threshold"} == {s.name for s in parameters.SPECS}


def test_topics_are_documented():
    for topic in ("`image`", "`image/compressed`", "`~/keypoints`", "`~/sky_keypoints`",
                  "`~/debug_image`", "`/diagnostics`"):
        assert topic in README


def test_no_placeholder_is_left():
    for marker in ("MEASURED_", "TEST_MINUTES", "TBD"):
        assert marker not in README, marker
