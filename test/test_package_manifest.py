"""package.xml says what a robot must install: `rosdep install` reads nothing else, so a module
the installed code imports without an exec_depend works here (pip put it in .venv/) and fails
on the robot at the first import."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from helpers import ROOT

#: rosdep keys of the Python modules whose import name is not their key
ROSDEP_KEY = {"cv2": "python3-opencv", "numpy": "python3-numpy", "sklearn": "python3-sklearn",
              "joblib": "python3-joblib", "yaml": "python3-yaml", "tqdm": "python3-tqdm"}
#: imported by the installed code, and on purpose not an exec_depend
NOT_FROM_ROSDEP = {"rosbags": "not packaged by apt: pip, as docs/robot-setup.md says",
                   "sky_filter_training": "the workstation's training package: `sky-filter "
                   "evaluate` and `pose-eval` dispatch to it and say so where it is absent"}
#: exec_depends that no installed file imports by name
INDIRECT = {"std_msgs": "the headers of every message the node sends and reads"}


def _installed_sources() -> list[Path]:
    return sorted((ROOT / "sky_filter_ros").rglob("*.py")) + sorted((ROOT / "launch").glob("*.py"))


def _required_imports(path: Path) -> set[str]:
    """Top-level names of the modules ``path`` imports, but those imported under a
    ``try: ... except ImportError`` (optional: the code goes on without them)."""
    optional: set[int] = set()
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError")
                for h in node.handlers):
            optional.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    names: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in optional:
            continue
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != "sky_filter_ros"}


def _exec_depends() -> set[str]:
    return {e.text or "" for e in ET.parse(ROOT / "package.xml").getroot().iter("exec_depend")}


def test_every_module_the_installed_code_needs_is_an_exec_depend():
    needed = {ROSDEP_KEY.get(m, m): m for p in _installed_sources() for m in _required_imports(p)
              if m not in NOT_FROM_ROSDEP}
    assert {"python3-opencv", "rclpy", "sensor_msgs"} <= set(needed)  # the scan finds them
    assert set(needed) - _exec_depends() == set(), "imported, but rosdep would not install"


def test_a_robot_installs_no_scikit_learn():
    """Scoring against labelled masks lives with training: the node and the bag tools run
    without scikit-learn, so rosdep must not pull it onto a robot."""
    assert "python3-sklearn" not in _exec_depends()
    assert not any("sklearn" in _required_imports(p) for p in _installed_sources())


def test_every_exec_depend_is_used():
    imported = {ROSDEP_KEY.get(m, m) for p in _installed_sources() for m in _required_imports(p)}
    assert _exec_depends() - imported - set(INDIRECT) == set(), "declared, but nothing imports it"


def test_an_import_under_try_import_error_is_optional(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("import cv2\ntry:\n    import matplotlib.pyplot\nexcept ImportError:\n"
                      "    pass\nfrom rclpy.node import Node\nfrom . import features\n")
    assert _required_imports(source) == {"cv2", "rclpy"}


def test_the_licence_is_the_one_package_xml_and_setup_py_declare():
    assert ET.parse(ROOT / "package.xml").getroot().findtext("license") == "Apache-2.0"
    assert 'license="Apache-2.0"' in (ROOT / "setup.py").read_text()
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text
    assert "END OF TERMS AND CONDITIONS" in text
