"""The parameter reference (docs/topics-and-parameters.md) documents exactly the parameters and
topics the node declares; the README stays a front door that links to every page."""

from __future__ import annotations

import re

from helpers import ROOT

from sky_filter_ros.settings import parameters

README = (ROOT / "README.md").read_text()
REFERENCE = (ROOT / "docs" / "topics-and-parameters.md").read_text()


def _section(title: str, text: str = REFERENCE) -> str:
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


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
    assert {"model", "sky_threshold", "mask.threshold"} <= documented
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
    assert set(values) | set(parameters.MODEL_OWNED) == {s.name for s in parameters.SPECS}
    assert not set(values) & set(parameters.MODEL_OWNED)  # set there, they would not follow


def test_every_topic_the_node_uses_is_documented():
    source = (ROOT / "sky_filter_ros" / "ros" / "node.py").read_text()
    topics = set(re.findall(r'create_(?:publisher|subscription)\(\s*\w+,\s*"([^"]+)"', source))
    topics |= set(re.findall(r'ImuReader\(self,\s*"([^"]+)"', source))  # on its helper node
    assert {"image", "image/compressed", "camera_info", "~/keypoints", "~/mask",
            "~/ignore_mask", "~/image_masked", "~/camera_info", "/diagnostics"} <= topics
    table = {cells[1].strip().strip("`") for line in _section("Topics").splitlines()
             if line.startswith("| `") for cells in [line.split("|")]}
    assert topics == table, (topics ^ table)


def test_no_placeholder_is_left():
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for marker in ("MEASURED_", "TEST_MINUTES", "TBD"):
            assert marker not in page.read_text(), (page.name, marker)


def test_the_readme_is_a_front_door_that_links_every_page():
    assert len(README.splitlines()) <= 250
    pages = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert len(pages) >= 6
    linked = set(re.findall(r"\(docs/([\w-]+\.md)", README))
    assert pages - linked == set(), "pages the README does not link"
    assert (ROOT / "CHANGELOG.rst").exists()


def test_every_local_link_of_the_docs_resolves():
    broken = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target:
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert broken == []
