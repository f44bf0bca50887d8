"""Files the package ships beside its code: the Fast DDS profile, the sample frames, configs.

In a source checkout (or pip's editable install) they sit at the repository root; after
``colcon build`` they are installed under ``share/sky_filter_ros/``, which the ament index finds.
Both the demo and the DDS settings look them up here, one way.
"""

from __future__ import annotations

from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parent.parent
PACKAGE_NAME = "sky_filter_ros"


def find(relative: str) -> Path | None:
    """``relative`` (e.g. ``config/fastdds_localhost.xml``) in the source tree, else in the
    installed share directory; None when neither has it."""
    here = SOURCE_ROOT / relative
    if here.exists():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        shared = Path(get_package_share_directory(PACKAGE_NAME)) / relative
    except (ImportError, LookupError, OSError):  # no ament index, or not installed by colcon
        return None
    return shared if shared.exists() else None


def require(relative: str) -> Path:
    """Like :func:`find`, but FileNotFoundError naming both places looked in."""
    found = find(relative)
    if found is None:
        raise FileNotFoundError(f"{relative} is neither in the source tree ({SOURCE_ROOT}) nor in "
                                f"the installed share/{PACKAGE_NAME}/")
    return found
