"""The private rclpy API the node needs, in one place, each use tested
(``test/test_rclpy_compat.py``), so an rclpy release that changes it fails one test here
rather than the node on a robot.

- The values given at start for parameters (``-p``, ``--params-file``), declared or not:
  rclpy keeps them in ``Node._parameter_overrides`` (Foxy to Kilted) and offers no public
  reader. The node needs them to coerce ``fov.radius: 640`` to a double as every other reader
  of the settings does, to refuse a value with its reason, and to name misspelt parameters.
- ``RCLError``: what ``rclpy.spin`` raises when SIGINT or SIGTERM shuts the context down while
  it builds its next wait set, a clean stop rather than a crash.
"""

from __future__ import annotations

from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

RCLError: type[Exception] = _rclpy.RCLError


def parameter_overrides(node: Any) -> dict[str, Any]:
    """The node's start values by name (rclpy ``Parameter`` objects); an rclpy without the
    attribute gives none, and rclpy's own checks then apply."""
    overrides = getattr(node, "_parameter_overrides", None)
    return overrides if isinstance(overrides, dict) else {}
