"""`colcon build` installs what a Jazzy robot needs, and the installed node starts."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import DOMAIN_ID, ROOT

from sky_filter_ros.ros import local_dds

PACKAGE_FILES = ["package.xml", "setup.py", "setup.cfg", "resource", "sky_filter_ros", "config",
                 "launch", "samples"]


@pytest.mark.slow
@pytest.mark.dds
def test_colcon_build_installs_node_launch_config_and_model(tmp_path):
    src = tmp_path / "ws" / "src" / "sky_filter_ros"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:  # as a git checkout has them: no module built in place here
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name,
                            ignore=shutil.ignore_patterns("*.so", "__pycache__"))
        else:
            shutil.copy(ROOT / name, src / name)
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    build = subprocess.run([f"{bin_dir}/colcon", "build", "--base-paths", "src"],
                           cwd=tmp_path / "ws", env=env, capture_output=True, text=True,
                           timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    install = tmp_path / "ws" / "install" / "sky_filter_ros"
    share = install / "share" / "sky_filter_ros"
    for rel in ("package.xml", "launch/sky_filter.launch.py", "config/sky_filter.yaml",
                "config/fastdds_localhost.xml", "samples/manifest.tsv", "samples/README.md"):
        assert (share / rel).is_file(), rel
    assert (install / "share" / "ament_index" / "resource_index" / "packages" /
            "sky_filter_ros").is_file()
    node = install / "lib" / "sky_filter_ros" / "sky_filter_node"
    assert node.is_file()
    models = sorted(install.glob("lib/python3*/site-packages/sky_filter_ros/models/*.joblib"))
    names = [m.name for m in models]
    assert names == ["sky_filter_blur.joblib", "sky_filter_default.joblib",
                     "sky_filter_mono.joblib"]
    default = models[names.index("sky_filter_default.joblib")]
    site = default.parents[2]
    # colcon compiled the four kernels (the build has a compiler here, as a robot's has)
    for kernel in ("_forest_kernel", "_patch_kernel", "_blend_kernel", "_mask_kernel"):
        assert list((site / "sky_filter_ros" / "filter").glob(f"{kernel}*.so")), kernel
    run_env = local_dds.environment(DOMAIN_ID, {**env, "PYTHONPATH": str(site)})
    proc = subprocess.Popen([str(node), "--ros-args", "-r", "__ns:=/colcon", "--params-file",
                             str(share / "config" / "sky_filter.yaml")], env=run_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "ready in" in line or len(lines) > 50:
                break
        text = "".join(lines)
        assert "ready in" in text, text
        assert str(default) in text  # the installed model, not the source tree's
        assert ("forests walked in C, patch statistics in C, mask's full-size pass in C, "
                "masked image blended in C"
                in text), text
    finally:
        proc.terminate()
        proc.wait(10)
    # `ros2 run sky_filter_ros sky-filter demo` runs lib/sky_filter_ros/sky-filter; with the
    # ament prefix set as install/setup.bash sets it, the installed demo finds the installed
    # samples and the node beside it, outside the source tree
    cli = install / "lib" / "sky_filter_ros" / "sky-filter"
    assert cli.is_file()
    demo_env = {**run_env, "AMENT_PREFIX_PATH": str(install)}
    demo = subprocess.run([str(cli), "demo", "--out", str(tmp_path / "demo"), "--rate", "4"],
                          cwd=tmp_path, env=demo_env, capture_output=True, text=True,
                          timeout=180)
    assert demo.returncode == 0, demo.stdout + demo.stderr  # 0: every frame came back
    assert f"from {share / 'samples'} " in demo.stdout, demo.stdout
    assert "frame 0: kept " in demo.stdout, demo.stdout
    for name in ("overlay", "mask", "masked"):
        assert list((tmp_path / "demo").glob(f"{name}_*.png")), demo.stdout
