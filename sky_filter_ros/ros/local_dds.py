"""DDS settings that keep traffic on this machine, for the demo, the bag player and the tests.

Large images need the Fast DDS profile in ``config/``: with the default 512 kB shared-memory
segment, 1280x966 frames fall back to fragmented UDP.
"""

from __future__ import annotations

import os
from pathlib import Path

from sky_filter_ros import package_files

PROFILE_NAME = "fastdds_localhost.xml"


def profile_path() -> Path | None:
    """The Fast DDS profile from the source tree, or from the installed share directory."""
    return package_files.find(f"config/{PROFILE_NAME}")


def environment(domain_id: int | None = None, base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (default os.environ) with localhost discovery, a domain id and the profile."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    profile = profile_path()
    if profile is not None and "FASTRTPS_DEFAULT_PROFILES_FILE" not in env:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    return env


def apply(domain_id: int | None = None) -> None:
    """Set these variables in this process (before rclpy.init)."""
    os.environ.update(environment(domain_id))
