"""The README documents exactly the parameters and topics the node declares."""

from __future__ import annotations

import re

from helpers import ROOT

from sky_filter_ros.settings import parameters

README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    start = README.index(f"\n## {title}\n")
    end = README.find("\n## ", start + 1)
    return README[start:end if end > 0 else None]


def _documented_parameters() -> set[str]:
    """Every backticked name in the first column of the Parameters table."""
    names: set[str] = set()
    for line in _section("Parameters").splitlines():
        if line.startswith("| `"):
            names.update(re.findall(r"`([^`]+)`", line.split("|")[1]))
    return names


def test_parameter_table_names_exactly_the_declared_parameters():
    declared = {s.name for s in parameters.SPECS}
    documented = _documented_parameters()
    assert documented - declared == set(), "documented but not declared"
    assert declared - documented == set(), "declared but not documented"


def test_parameter_table_ranges_are_the_declared_ones():
    for line in _section("Parameters").splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip() for c in line.split("|")[1:-1]]
        for name in re.findall(r"`([^`]+)`", cells[0]):
            accepted = parameters.SPEC_BY_NAME[name].range_text()
            assert accepted == cells[3], (name, accepted, cells[3])


def test_every_parameter_is_in_the_default_yaml_or_comes_from_the_model():
    values = parameters.read_yaml(ROOT / "config" / "sky_filter.yaml")
    assert set(values) | {"sky_threshold"} == {s.name for s in parameters.SPECS}


def test_every_topic_the_node_uses_is_documented():
    source = (ROOT / "sky_filter_ros" / "ros" / "node.py").read_text()
    topics = set(re.findall(r'create_(?:publisher|subscription)\(\s*\w+,\s*"([^"]+)"', source))
    assert {"image", "image/compressed", "camera_info", "~/keypoints", "~/mask",
            "~/ignore_mask", "~/image_masked", "~/camera_info", "/diagnostics"} <= topics
    table = {cells[1].strip().strip("`") for line in _section("Topics").splitlines()
             if line.startswith("| `") for cells in [line.split("|")]}
    assert topics == table, (topics ^ table)


def test_no_placeholder_is_left():
    for marker in ("MEASURED_", "TEST_MINUTES", "TBD"):
        assert marker not in README, marker
