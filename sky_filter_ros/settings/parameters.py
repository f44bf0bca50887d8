"""The node's parameters and their mapping to a SkyFilter. ROS-free, so the bag tools and the
``sky-filter`` command read the node's own YAML with the same rules.

The ``orb.*`` and ``fov.*`` parameters, ``sky_threshold`` and ``max_image_pixels`` are generated
from the settings dataclasses' own field declarations (:mod:`.spec`); only the
parameters that exist for the node alone (model path, outputs, QoS) are declared here.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Callable, Collection, Iterable, Mapping
from pathlib import Path
from typing import Any

import cv2

from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter import model
from sky_filter_ros.filter.dense_mask import MaskSettings
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_ros.filter.fov import FovSettings
from sky_filter_ros.filter.pipeline import (
    DEFAULT_MODEL_PATH,
    MONO_MODEL_PATH,
    SHIPPED_MODELS,
    CameraSettings,
    FilterSettings,
    SkyFilter,
    model_path_for,
)
from sky_filter_ros.settings.spec import Spec, from_values, specs_of

NODE_NAME = "sky_filter"

_filter_specs = {s.name: s for s in specs_of(FilterSettings)}
_mask_specs = {s.name: s for s in specs_of(MaskSettings, "mask.")}
#: parameters whose default is the model file's own value: until a value is set they hold it,
#: and follow the model when ``model`` changes (a value set at start or later stays)
MODEL_OWNED: dict[str, Callable[[model.ModelFile], float]] = {
    "sky_threshold": lambda m: float(m.operating_threshold),
    "mask.threshold": lambda m: float(m.mask_operating_threshold),
}
SPECS: tuple[Spec, ...] = (
    Spec("model", "auto", str, "the model: auto (default for colour frames, mono for mono8 / "
         "mono16 ones), " + ", ".join(SHIPPED_MODELS) + ", or the path of a model file"),
    # None: the default is the operating threshold recorded in the model file, and it follows
    # the model when the model changes until a value is set
    dataclasses.replace(_filter_specs["sky_threshold"], default=None),
    *specs_of(OrbSettings, "orb."),
    *specs_of(FovSettings, "fov."),
    *(dataclasses.replace(spec, default=None) if spec.name in MODEL_OWNED else spec
      for spec in _mask_specs.values()),
    *specs_of(CameraSettings, "camera."),
    Spec("publish_sky_keypoints", False, bool, "also publish the removed keypoints on "
         "~/sky_keypoints"),
    Spec("publish_image_masked", False, bool, "publish ~/image_masked (the input with sky and "
         "out-of-view pixels smoothly filled) while it has subscribers"),
    _filter_specs["max_image_pixels"],
    Spec("opencv_threads", 0, int, "most threads OpenCV may use in this process (ORB, resizes, "
         "colour conversions); 0 = auto: in the node one thread, and OpenCV's default (one "
         "per core) for the keypoint route once one thread falls behind the camera; in the "
         "bag tools OpenCV's default", 0, 256),
    Spec("qos.reliable", False, bool, "subscribe with reliable QoS instead of sensor data "
         "(best effort); read at start", read_only=True),
    Spec("qos.depth", 5, int, "subscription queue depth; read at start", 1, 100, read_only=True),
    Spec("input.compressed", False, bool, "subscribe to image/compressed (CompressedImage) "
         "instead of image; read at start", read_only=True),
)
SPEC_BY_NAME = {s.name: s for s in SPECS}
#: ORB settings that define what the model's features mean: read from the model file (what it
#: was trained with), never set, so a value that would make its features wrong cannot be given
FIXED_BY_MODEL = ("orb.wta_k", "orb.patch_size", "orb.score_type")
#: the node shows the ones a user may ask about as parameters holding the model's values; a
#: change to them is refused with the reason
SHOWN_FIXED: tuple[Spec, ...] = tuple(
    dataclasses.replace(spec, description=spec.description + "; read from the model file, "
                        "fixed (its features need it)")
    for spec in specs_of(OrbSettings, "orb.", parameters_only=False)
    if spec.name in ("orb.patch_size", "orb.score_type"))


def fixed_values(model_file: model.ModelFile) -> dict[str, Any]:
    """The values of :data:`SHOWN_FIXED` for this model (its training run's)."""
    trained = model_file.metadata.get("orb", {})
    return {spec.name: trained.get(spec.name[4:], spec.default) for spec in SHOWN_FIXED}


#: parameters of an earlier release, refused with the name that replaced them (a value given
#: under the old name would otherwise be ignored, and another model would run)
RENAMED = {"model_path": "model"}


def model_path(choice: str, input_kind: str = "colour") -> Path:
    """The model file the ``model`` parameter selects for frames of ``input_kind`` (colour or
    mono): ``auto`` is the shipped model for that kind of frame."""
    if choice == "auto":
        return MONO_MODEL_PATH if input_kind == "mono" else DEFAULT_MODEL_PATH
    return model_path_for(choice)


def load_model(path: str | Path) -> model.ModelFile:
    """The model file at ``path``, read once for as long as the file stays the same (a
    parameter change reads the new model's threshold before the change is applied)."""
    resolved = Path(path).resolve()
    try:
        stat = resolved.stat()
    except OSError:
        return model.load(resolved)  # raises ModelError with the reason
    return _load_cached(str(resolved), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int, size: int) -> model.ModelFile:
    return model.load(path)


def fixed_reason(name: str) -> str | None:
    """Why a parameter cannot be given, or None when it can."""
    if name in FIXED_BY_MODEL:
        return (f"{name} is fixed by the model: its features were computed with the value it "
                "was trained with (read from the model file); train a model to change it")
    if name in RENAMED:
        return f"{name} is now {RENAMED[name]!r}: a shipped model's name or a model file's path"
    return None


def check_all(values: Mapping[str, Any]) -> str | None:
    """None when every value is a known parameter within its range, else the first reason."""
    for name, value in values.items():
        spec = SPEC_BY_NAME.get(name)
        fixed = fixed_reason(name)
        if fixed:
            return fixed
        if spec is None:
            close = closest(name)
            return f"unknown parameter {name!r}" + (f" (did you mean {close!r}?)" if close else "")
        if value is None and spec.default is None:
            continue
        reason = spec.check(value)
        if reason:
            return reason
    return None


def filter_settings(values: Mapping[str, Any], model_file: model.ModelFile,
                    from_model: Collection[str] = ()) -> FilterSettings:
    """FilterSettings from parameter values for this model (missing ones take their defaults,
    the ORB settings of :data:`FIXED_BY_MODEL` and the unset ones of :data:`MODEL_OWNED` the
    model's own); SettingsError naming the first value that is unknown, out of range or
    inconsistent.

    ``from_model``: names of :data:`MODEL_OWNED` that take the model's value whatever they
    hold (a node whose threshold nobody set follows its model)."""
    reason = check_all(values)
    if reason:
        raise SettingsError(reason)
    flat = dict(values)
    for name, own in MODEL_OWNED.items():
        if name in from_model or flat.get(name) is None:
            flat[name] = own(model_file)
    trained = model_file.metadata.get("orb", {})
    fixed = {name[4:]: trained[name[4:]] for name in FIXED_BY_MODEL if name[4:] in trained}
    settings = dataclasses.replace(from_values(FilterSettings, flat),
                                   orb=dataclasses.replace(from_values(OrbSettings, flat, "orb."),
                                                           **fixed),
                                   fov=from_values(FovSettings, flat, "fov."),
                                   mask=from_values(MaskSettings, flat, "mask."),
                                   camera=from_values(CameraSettings, flat, "camera."))
    settings.validate()
    return settings


def build_filter(values: Mapping[str, Any], current: SkyFilter | None = None,
                 input_kind: str = "colour", from_model: Collection[str] = ()) -> SkyFilter:
    """The SkyFilter for these parameter values: what the node and the command line both run.

    ``input_kind`` (colour, mono): the frames ``model: auto`` chooses for. The model file is
    loaded only when ``model`` names another file than ``current``'s; otherwise ``current`` is
    reconfigured (and keeps its field-of-view cache). Raises SettingsError or ModelError, and
    changes nothing, when the values cannot be used.
    """
    reason = check_all(values)
    if reason:
        raise SettingsError(reason)
    path = str(model_path(str(values.get("model") or "auto"), input_kind))
    if current is not None and path == current.model_path:
        model_file = current.model
    else:
        model_file = load_model(path)
    settings = filter_settings({k: v for k, v in values.items() if k != "model"}, model_file,
                               from_model)
    if current is not None:
        return current.reconfigure(settings, model_file=model_file, model_path=path)
    return SkyFilter(model_file, settings, path)


def apply_opencv_threads(values: Mapping[str, Any]) -> int:
    """Set the process's OpenCV thread pool from ``opencv_threads``; the count now in effect.

    Why a parameter: OpenCV runs ORB and its image passes on a pool of one thread per core,
    which shortens a frame but on a robot competes with the vSLAM stack beside the node for the
    same cores; which matters more is the robot's call (the trade-off measured through the live
    node: ``benchmarks/bench_node.py --opencv-threads``, docs/speed.md). A process-wide setting,
    so the bag tools apply it themselves, not the SkyFilter they build; the node sets its
    count per frame instead (``sky_filter_ros/ros/opencv_threads.py``: at 0 one thread until
    it falls behind), where this gives 0 OpenCV's default."""
    count = int(values.get("opencv_threads", SPEC_BY_NAME["opencv_threads"].default))
    cv2.setNumThreads(count if count > 0 else -1)  # OpenCV: below 0 is its default
    return cv2.getNumThreads()


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict):
            _flatten(name, value, out)
        else:
            out[name] = value


def read_yaml(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """The parameters for ``node_name`` from a ROS 2 parameter YAML, flattened to dotted names:
    its section for the node at the root (``sky_filter``, ``/**`` and the like), else the first
    one for a node of that name in a namespace (a file written for ``/front/sky_filter``)."""
    import yaml

    sections = {str(k): v for k, v in (yaml.safe_load(Path(path).read_text()) or {}).items()}
    applying = [k for k in sections if applies_to(k, f"/{node_name}")] or \
        [k for k in sections if _names_node(k, node_name)]
    section = sections[applying[0]] if applying else None
    if section is None or "ros__parameters" not in section:
        raise SettingsError(f"{path} has no ros__parameters for node {node_name!r}")
    flat: dict[str, Any] = {}
    _flatten("", section["ros__parameters"], flat)
    reason = check_all(flat)
    if reason:
        raise SettingsError(f"{path}: {reason}")
    return flat


def _tokens(name: str) -> list[str]:
    return [t for t in name.strip("/").split("/") if t]


def _tokens_match(pattern: list[str], name: list[str]) -> bool:
    if not pattern:
        return not name
    if pattern[0] == "**":
        return any(_tokens_match(pattern[1:], name[i:]) for i in range(len(name) + 1))
    return bool(name) and pattern[0] in ("*", name[0]) and _tokens_match(pattern[1:], name[1:])


def _names_node(key: str, node_name: str) -> bool:
    """Whether a parameter file's section ``key`` is written for a node of this name, in any
    namespace (its last token is the name)."""
    return _tokens(key)[-1:] == [node_name]


def applies_to(key: str, fully_qualified_name: str) -> bool:
    """Whether ROS 2 applies a parameter file's section ``key`` to the node of that name: rcl
    reads a key without a leading slash from the root, ``*`` as one name token and ``**`` as
    any number of them."""
    return _tokens_match(_tokens(key), _tokens(fully_qualified_name))


def sections_not_applied(path: str | Path, fully_qualified_name: str) -> list[str]:
    """The sections of a parameter YAML that name this node (their last token is its name)
    but that ROS 2 does not apply to it: a file written for the node at the root and given to a
    namespaced one (``sky_filter:`` for ``/front/sky_filter``), whose values rcl then ignores
    without a word. An unreadable file gives no sections: rcl has refused it already."""
    import yaml

    try:
        document = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return []
    node = _tokens(fully_qualified_name)[-1]
    return [str(key) for key, section in document.items()
            if isinstance(section, dict) and "ros__parameters" in section
            and _names_node(str(key), node) and not applies_to(str(key), fully_qualified_name)]


#: parameters every rclpy node has, or that rclpy reads itself
ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
_PREFIXES = tuple(sorted({s.name.split(".")[0] + "." for s in SPECS if "." in s.name}))


def misspelt(names: Iterable[str]) -> list[tuple[str, str | None]]:
    """The given parameter names (a file's, the command line's) that look meant for this node
    but are none of its parameters, each with the closest real name, if one is close.

    ROS 2 keeps a value for a parameter nobody declares without a word, so ``sky_treshold:
    0.6`` in a parameter file would leave the model's threshold running. A file keyed ``/**``
    may hold other nodes' parameters too: only names under this node's prefixes (``orb.``,
    ``fov.`` ...) or close to one of its names are reported."""
    out = []
    for name in sorted(names):
        if name in SPEC_BY_NAME or name in ROS_OWN_PARAMETERS or name.startswith("qos_overrides."):
            continue
        close = closest(name)
        if close or name.startswith(_PREFIXES):
            out.append((name, close))
    return out


def closest(name: str) -> str | None:
    """This node's parameter closest to ``name``, if one is close (a typo's likely meaning)."""
    close = difflib.get_close_matches(name, list(SPEC_BY_NAME), n=1, cutoff=0.75)
    return close[0] if close else None
