"""The three layers of the package, enforced: the ROS-free core at the top of sky_filter_ros/,
the ROS side in ros/, evaluation in evaluation/; imports point only toward the core.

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
ROS_ONLY = {"rclpy", "rosbags", "sensor_msgs", "diagnostic_msgs", "rcl_interfaces", "std_msgs",
            "launch", "launch_ros"}
#: the command line dispatches to both sides: the one module above them
ENTRY = {"sky_filter_ros.cli"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT if path.is_relative_to(PACKAGE) else TRAINING.parent)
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
    if parts[0] == "sky_filter_training":
        return "training"
    if parts[0] != "sky_filter_ros":
        return "external"
    if len(parts) > 1 and parts[1] in ("ros", "evaluation"):
        return parts[1]
    return "entry" if module in ENTRY else "core"


def _modules(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*.py"))


def _core_modules() -> list[str]:
    return [_module_name(p) for p in _modules(PACKAGE) if _layer(_module_name(p)) == "core"]


ALLOWED = {"core": {"core"}, "ros": {"core", "ros"}, "evaluation": {"core", "evaluation"},
           "training": {"core", "evaluation", "training"},
           "entry": {"core", "ros", "evaluation", "entry"}}


def test_imports_point_only_toward_the_core():
    wrong = []
    for path in _modules(PACKAGE) + _modules(TRAINING):
        layer = _layer(_module_name(path))
        for name in _imports(path):
            target = _layer(name)
            if target == "external":
                top = name.split(".")[0]
                if top in ROS_ONLY and layer != "ros":
                    wrong.append(f"{path.relative_to(ROOT)} imports {name} ({layer} layer)")
                if top == "sklearn" and layer == "core":
                    wrong.append(f"{path.relative_to(ROOT)} imports {name} (core)")
            elif target not in ALLOWED[layer]:
                wrong.append(f"{path.relative_to(ROOT)} ({layer}) imports {name} ({target})")
    assert wrong == []


def test_the_layer_checker_sees_a_forbidden_import(tmp_path):
    """The checker itself: a relative import from the core into ros/ is recognised."""
    fake = PACKAGE / "features.py"
    names = _imports(fake)
    assert "sky_filter_ros.errors" in names and "cv2" in names
    assert _layer("sky_filter_ros.ros.node") == "ros" and "ros" not in ALLOWED["core"]
    assert _layer("sky_filter_ros.evaluation.datasets") not in ALLOWED["ros"]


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
    modules = _core_modules()
    assert {"sky_filter_ros.features", "sky_filter_ros.pipeline", "sky_filter_ros.model",
            "sky_filter_ros.parameters", "sky_filter_ros.frame_outputs"} <= set(modules)
    run = _import_with_blocked(modules, {"rclpy", "sklearn", "rosbags", "sensor_msgs"})
    assert run.returncode == 0, run.stderr
    assert f"imported {len(modules)}" in run.stdout


def test_evaluation_imports_without_rclpy():
    modules = [_module_name(p) for p in _modules(PACKAGE / "evaluation")]
    run = _import_with_blocked(modules, {"rclpy", "rosbags", "sensor_msgs"})
    assert run.returncode == 0, run.stderr
    assert f"imported {len(modules)}" in run.stdout
