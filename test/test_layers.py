"""The layers of the project, enforced; imports point only down, toward the algorithm.

From the bottom: ``base`` (errors, how a setting is declared, where the package's files are),
``filter/`` (the algorithm), ``settings`` (the node's parameters, built from the algorithm's
settings), ``ros/messages/`` (message <-> array, no rclpy), ``ros/`` (rclpy and rosbags live
here only) and the ``sky-filter`` command above them all. Training and evaluation (scikit-learn)
stand beside the ROS side on the algorithm; research stands above training and is imported by
nothing of the product.

Two kinds of check: every ``import`` statement of every module (read from the source, so a lazy
import inside a function counts too), and real imports in a fresh interpreter where the
forbidden packages cannot be imported at all.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from helpers import ROOT

PACKAGE = ROOT / "sky_filter_ros"
TRAINING = ROOT / "training" / "sky_filter_training"
RESEARCH = ROOT / "research"
ROS_ONLY = {"rclpy", "rosbags", "sensor_msgs", "diagnostic_msgs", "rcl_interfaces", "std_msgs",
            "launch", "launch_ros"}
BASE = {"sky_filter_ros", "sky_filter_ros.errors", "sky_filter_ros.package_files",
        "sky_filter_ros.process_memory",
        "sky_filter_ros.settings", "sky_filter_ros.settings.spec"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(TRAINING.parent if path.is_relative_to(TRAINING) else ROOT)
    parts = list(rel.with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of everything ``path`` imports, relative imports resolved."""
    tree = ast.parse(path.read_text())
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
                out.update(f"{prefix}.{a.name}" if not node.module else prefix
                           for a in node.names)
                if not node.module:
                    out.add(prefix)
            else:
                out.add(node.module or "")
    return out


def _layer(module: str) -> str:
    parts = module.split(".")
    if parts[0] in ("sky_filter_training", "research"):
        return "training" if parts[0] == "sky_filter_training" else "research"
    if parts[0] != "sky_filter_ros":
        return "external"
    if module in BASE:
        return "base"
    if module == "sky_filter_ros.cli":
        return "entry"
    if parts[1:2] == ["ros"]:
        return "messages" if parts[2:3] == ["messages"] else "ros"
    return {"filter": "filter", "settings": "settings"}.get(parts[1], "unplaced")


def _modules(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*.py"))


def _modules_of(*layers: str) -> list[str]:
    return [m for p in _modules(PACKAGE) for m in [_module_name(p)] if _layer(m) in layers]


ALLOWED = {"base": {"base"}, "filter": {"base", "filter"},
           "settings": {"base", "filter", "settings"},
           "messages": {"base", "filter", "messages"},
           "ros": {"base", "filter", "settings", "messages", "ros"},
           # the command's evaluate / pose-eval dispatch to training's evaluation when it is
           # installed (a workstation), with a clear message where it is not (a robot)
           "entry": {"base", "filter", "settings", "messages", "ros", "entry", "training"},
           "training": {"base", "filter", "settings", "training"},
           "research": {"base", "filter", "settings", "training", "research"}}


def test_imports_point_only_toward_the_core():
    wrong = []
    for path in _modules(PACKAGE) + _modules(TRAINING) + _modules(RESEARCH):
        layer = _layer(_module_name(path))
        assert layer != "unplaced", f"{path.relative_to(ROOT)} belongs to no layer"
        for name in _imports(path):
            target = _layer(name)
            if target == "external":
                top = name.split(".")[0]
                if top in ROS_ONLY and layer != "ros":
                    wrong.append(f"{path.relative_to(ROOT)} imports {name} ({layer} layer)")
                if top == "pyorbslam3":  # GPL-3.0: the SLAM benchmark's optional tool only
                    wrong.append(f"{path.relative_to(ROOT)} imports {name}")
                if top == "sklearn" and layer not in ("training", "research"):
                    wrong.append(f"{path.relative_to(ROOT)} imports {name} ({layer})")
            elif target not in ALLOWED[layer]:
                wrong.append(f"{path.relative_to(ROOT)} ({layer}) imports {name} ({target})")
    assert wrong == []


def test_the_layer_checker_sees_a_forbidden_import():
    """The checker itself: imports are read, and an upward one is recognised as such."""
    names = _imports(PACKAGE / "filter" / "features.py")
    assert "sky_filter_ros.errors" in names and "cv2" in names
    assert _layer("sky_filter_ros.ros.node") == "ros" and "ros" not in ALLOWED["filter"]
    assert _layer("sky_filter_ros.ros.messages.keypoint_cloud") == "messages"
    assert _layer("sky_filter_training.evaluation.datasets") not in ALLOWED["ros"]
    assert "research" not in ALLOWED["training"] | ALLOWED["entry"]


def test_no_study_is_installed_with_the_product():
    """Studies live in research/: neither package ships a study module."""
    studies = {p.stem for p in (RESEARCH / "studies").glob("*.py")} - {"__init__"}
    assert {"blur", "few_shot", "forest_size", "learning_curve"} <= studies
    shipped = {p.stem for p in _modules(PACKAGE) + _modules(TRAINING)}
    assert studies & shipped == set()


def _import_with_blocked(modules: list[str], blocked: set[str]) -> subprocess.CompletedProcess:
    code = f"""
import importlib, importlib.abc, sys
BLOCKED = {sorted(blocked)!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked in this test")
        return None
sys.meta_path.insert(0, Block())
for m in {modules!r}:
    importlib.import_module(m)
leaked = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
assert not leaked, leaked
print("imported", len({modules!r}))
"""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def test_the_core_imports_without_rclpy_or_scikit_learn():
    modules = _modules_of("base", "filter", "settings", "messages")
    assert {"sky_filter_ros.filter.features", "sky_filter_ros.filter.pipeline",
            "sky_filter_ros.filter.model", "sky_filter_ros.settings.parameters",
            "sky_filter_ros.ros.messages.frame_outputs"} <= set(modules)
    run = _import_with_blocked(modules, {"rclpy", "sklearn", "rosbags", "sensor_msgs"})
    assert run.returncode == 0, run.stderr
    assert f"imported {len(modules)}" in run.stdout


def test_the_robot_side_imports_without_scikit_learn_or_training():
    """What a robot installs (package.xml has no python3-sklearn) runs without it."""
    modules = _modules_of("base", "filter", "settings", "messages", "ros", "entry")
    run = _import_with_blocked(modules, {"sklearn", "sky_filter_training", "research"})
    assert run.returncode == 0, run.stderr
    assert f"imported {len(modules)}" in run.stdout


def test_evaluation_imports_without_rclpy():
    modules = [_module_name(p) for p in _modules(TRAINING / "evaluation")]
    run = _import_with_blocked(modules, {"rclpy", "rosbags", "sensor_msgs"})
    assert run.returncode == 0, run.stderr
    assert f"imported {len(modules)}" in run.stdout
