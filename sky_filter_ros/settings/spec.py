"""One description per setting: its type, default, range and meaning, kept beside the field.

Settings dataclasses (:class:`~sky_filter_ros.filter.features.OrbSettings`, ``fov.FovSettings``,
``FilterSettings``) declare each field with :func:`setting`. Validation, the node's ROS parameter
descriptors, the check of a parameter YAML and the ``sky-filter`` command-line options are all
generated from that one declaration, so a range can never be written twice and disagree.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from sky_filter_ros.errors import SettingsError

_SPEC_KEY = "sky_filter_spec"
T = TypeVar("T")


def coerced(kind: type, value: Any) -> Any:
    """``value`` as a setting of type ``kind`` holds it: an integer given for a float becomes
    that float (a YAML file or a command line writes ``640`` for a radius of 640.0), so every
    reader of settings (the node's parameters, a parameter file, the CLI) takes the same
    values; anything else is returned unchanged, to be checked."""
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


@dataclass(frozen=True)
class Spec:
    """A named setting: what a ROS parameter, a YAML key or a CLI option holds."""

    name: str
    default: Any  # None: taken from somewhere else at run time (sky_threshold: the model file)
    type: type
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> str | None:
        """None when ``value`` is acceptable, else the reason it is not."""
        value = coerced(self.type, value)
        if not isinstance(value, self.type) or (self.type is int and isinstance(value, bool)):
            return (f"{self.name} must be {self.type.__name__}, got {type(value).__name__} "
                    f"{value!r}")
        number: Any = value  # an int or float here: the isinstance check above narrows to object
        if self.low is not None and self.high is not None and not self.low <= number <= self.high:
            return f"{self.name}={value} is outside [{self.low:g}, {self.high:g}]"
        if self.choices and value not in self.choices:
            return f"{self.name}={value!r} is not one of {', '.join(self.choices)}"
        return None

    def range_text(self) -> str:
        """The accepted values as the README and --help print them."""
        if self.choices:
            return ", ".join(self.choices)
        if self.low is not None and self.high is not None:
            if self.type is int:
                return f"{int(self.low)}..{int(self.high)}"
            return f"{self.low:g}..{self.high:g}"
        return ""


def setting(default: Any, description: str, *, low: float | None = None,
            high: float | None = None, choices: tuple[str, ...] = (),
            parameter: bool = True) -> Any:
    """A dataclass field with its description and range.

    ``parameter=False`` keeps a field out of the node's parameters (a value the model fixes).
    """
    meta = {"description": description, "low": low, "high": high, "choices": choices,
            "parameter": parameter}
    return dataclasses.field(default=default, metadata={_SPEC_KEY: meta})


def specs_of(cls: type, prefix: str = "", parameters_only: bool = True) -> tuple[Spec, ...]:
    """The Specs of a settings dataclass's fields, named ``prefix + field name``."""
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(_SPEC_KEY)
        if meta is None or (parameters_only and not meta["parameter"]):
            continue
        out.append(Spec(prefix + f.name, f.default, type(f.default), meta["description"],
                        meta["low"], meta["high"], choices=meta["choices"]))
    return tuple(out)


def check_fields(obj: Any) -> None:
    """SettingsError naming the first field of a settings dataclass outside its declared range."""
    for spec in specs_of(type(obj), parameters_only=False):
        reason = spec.check(getattr(obj, spec.name))
        if reason:
            raise SettingsError(f"invalid {type(obj).__name__}: {reason}")


def from_values(cls: type[T], values: Mapping[str, Any], prefix: str = "") -> T:
    """An instance of ``cls`` from the flat ``prefix.field`` entries of ``values`` (others keep
    their defaults); ints given for float fields are converted."""
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        key = prefix + f.name
        if key in values:
            kwargs[f.name] = coerced(type(f.default), values[key])
    return cls(**kwargs)
