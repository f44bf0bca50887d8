"""ament_python build of sky_filter_ros: `colcon build` on a ROS 2 Jazzy robot, or pip here."""

import os
from glob import glob

from setuptools import Extension, find_packages, setup

package_name = "sky_filter_ros"


def tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing ``folder`` under share/<package>/, subfolders kept."""
    return [(f"share/{package_name}/{root}", [os.path.join(root, f) for f in files])
            for root, _, files in sorted(os.walk(folder)) if files]


setup(
    name=package_name,
    version="0.4.0",
    packages=find_packages(include=[package_name, f"{package_name}.*"]),
    package_data={package_name: ["models/*.joblib", "models/*.md", "py.typed", "filter/*.pyi"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/launch", glob("launch/*.launch.py")),
        (f"share/{package_name}/config", glob("config/*.yaml") + glob("config/*.xml")),
        *tree("samples"),  # the demo's and make-sample-bag's frames (sky_filter_ros.package_files)
    ],
    # the compiled forest walk, the keypoints' patch statistics, the mask's full-size pass
    # and the masked image's blend
    # (plain C, no numpy headers); optional: without a compiler the package installs and runs
    # them in numpy, the same results 3-20x slower (docs/speed.md). No fused multiply-adds:
    # the float arithmetic must round as numpy's does, on aarch64 too
    ext_modules=[Extension(f"{package_name}.filter.{kernel}",
                           [f"{package_name}/filter/{kernel}.c"],
                           depends=[f"{package_name}/filter/_kernel_buffers.h"],
                           extra_compile_args=["-O3", "-ffp-contract=off"], optional=True)
                 for kernel in ("_forest_kernel", "_patch_kernel", "_blend_kernel",
                                "_mask_kernel")],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="sky_filter_ros maintainers",
    maintainer_email="maintainers@sky-filter-ros.invalid",
    description="Sky keypoint filter for fisheye vSLAM front ends (ROS 2 node).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sky_filter_node = sky_filter_ros.ros.node:main",
            "sky-filter = sky_filter_ros.cli:main",
        ],
    },
)
