"""The node's parameters: one table of names, types, ranges and meanings, and their mapping to
pipeline settings. ROS-free, so the bag tools read the node's own YAML with the same rules.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .features import FeatureError, FovSettings, OrbSettings
from .pipeline import DEFAULT_MAX_IMAGE_PIXELS, FilterSettings

NODE_NAME = "sky_filter"


@dataclass(frozen=True)
class Spec:
    name: str
    default: Any  # None: taken from the model file (sky_threshold)
    type: type
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> str | None:
        """None when ``value`` is acceptable, else the reason it is not."""
        if self.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, self.type) or (self.type is int and isinstance(value, bool)):
            return f"{self.name} must be {self.type.__name__}, got {type(value).__name__}"
        if self.low is not None and not self.low <= value <= self.high:
            return f"{self.name}={value} is outside [{self.low}, {self.high}]"
        if self.choices and value not in self.choices:
            return f"{self.name}={value!r} is not one of {', '.join(self.choices)}"
        return None


_orb = OrbSettings()
_fov = FovSettings()
SPECS: tuple[Spec, ...] = (
    Spec("model_path", "", str, "model file (.joblib); empty = the model shipped with the package"),
    Spec("sky_threshold", None, float, "keypoints with sky probability >= this are removed; "
         "default: the operating threshold recorded in the model file", 0.0, 1.0),
    Spec("orb.n_features", _orb.n_features, int, "ORB: maximum number of keypoints", 1, 100000),
    Spec("orb.scale_factor", _orb.scale_factor, float, "ORB: pyramid decimation ratio", 1.01, 4.0),
    Spec("orb.n_levels", _orb.n_levels, int, "ORB: number of pyramid levels", 1, 32),
    Spec("orb.edge_threshold", _orb.edge_threshold, int, "ORB: border where no features are "
         "detected, pixels", 0, 255),
    Spec("orb.first_level", _orb.first_level, int, "ORB: pyramid level of the source image",
         0, 31),
    Spec("orb.fast_threshold", _orb.fast_threshold, int, "ORB: FAST corner threshold", 0, 255),
    Spec("orb.patch_size", _orb.patch_size, int, "ORB: descriptor patch size, pixels", 2, 255),
    Spec("orb.score_type", _orb.score_type, str, "ORB: keypoint ranking score",
         choices=("harris", "fast")),
    Spec("fov.mode", _fov.mode, str, "field of view: auto (detect the fisheye circle once per "
         "frame size), circle (centre and radius below), file (mask image), none (whole frame)",
         choices=("auto", "circle", "file", "none")),
    Spec("fov.center_x", _fov.center_x, float, "fov circle centre x, pixels (mode circle)",
         -1e5, 1e5),
    Spec("fov.center_y", _fov.center_y, float, "fov circle centre y, pixels (mode circle)",
         -1e5, 1e5),
    Spec("fov.radius", _fov.radius, float, "fov circle radius, pixels (mode circle)", 0.0, 1e5),
    Spec("fov.mask_file", _fov.mask_file, str, "fov mask image, non-zero = inside (mode file)"),
    Spec("fov.margin", _fov.margin, float, "keypoints closer than this to the rim are dropped, "
         "pixels", 0.0, 1000.0),
    Spec("publish_sky_keypoints", False, bool, "also publish the removed keypoints on "
         "~/sky_keypoints"),
    Spec("max_image_pixels", DEFAULT_MAX_IMAGE_PIXELS, int, "larger images are refused and "
         "counted", 1, 200_000_000),
    Spec("qos.reliable", False, bool, "subscribe with reliable QoS instead of sensor data "
         "(best effort); read at start", read_only=True),
    Spec("qos.depth", 5, int, "subscription queue depth; read at start", 1, 100, read_only=True),
    Spec("input.compressed", False, bool, "subscribe to image/compressed (CompressedImage) "
         "instead of image; read at start", read_only=True),
)
SPEC_BY_NAME = {s.name: s for s in SPECS}


def check_all(values: dict[str, Any]) -> str | None:
    for name, value in values.items():
        spec = SPEC_BY_NAME.get(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        reason = spec.check(value)
        if reason:
            return reason
    return None


def filter_settings(values: dict[str, Any], default_threshold: float) -> FilterSettings:
    """FilterSettings from parameter values (missing ones take their defaults)."""
    reason = check_all(values)
    if reason:
        raise FeatureError(reason)
    v = {s.name: s.default for s in SPECS}
    v.update(values)
    threshold = default_threshold if v["sky_threshold"] is None else float(v["sky_threshold"])
    orb = OrbSettings(n_features=v["orb.n_features"], scale_factor=float(v["orb.scale_factor"]),
                      n_levels=v["orb.n_levels"], edge_threshold=v["orb.edge_threshold"],
                      first_level=v["orb.first_level"], fast_threshold=v["orb.fast_threshold"],
                      patch_size=v["orb.patch_size"], score_type=v["orb.score_type"])
    fov = FovSettings(mode=v["fov.mode"], center_x=float(v["fov.center_x"]),
                      center_y=float(v["fov.center_y"]), radius=float(v["fov.radius"]),
                      mask_file=v["fov.mask_file"], margin=float(v["fov.margin"]))
    settings = FilterSettings(orb, fov, threshold, int(v["max_image_pixels"]))
    settings.validate()
    return settings


def _flatten(prefix: str, tree: dict[str, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict):
            _flatten(name, value, out)
        else:
            out[name] = value


def read_yaml(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """The parameters for ``node_name`` from a ROS 2 parameter YAML, flattened to dotted names."""
    import yaml

    document = yaml.safe_load(Path(path).read_text()) or {}
    section = None
    for key in (node_name, f"/{node_name}", "/**", "**"):
        if key in document:
            section = document[key]
            break
    if section is None or "ros__parameters" not in section:
        raise FeatureError(f"{path} has no ros__parameters for node {node_name!r}")
    flat: dict[str, Any] = {}
    _flatten("", section["ros__parameters"], flat)
    reason = check_all(flat)
    if reason:
        raise FeatureError(f"{path}: {reason}")
    return flat
