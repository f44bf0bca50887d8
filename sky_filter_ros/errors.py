"""Every failure this package reports on purpose, under one base class.

A caller that wants "anything sky_filter_ros refused" catches :class:`SkyFilterError`; one that
must react differently (the node counts bad frames by kind, refuses a bad parameter, refuses to
start on a bad model file) catches the subclass it means. Each subclass is also a ``ValueError``
where the cause is a value handed in, so plain Python callers keep working.
"""

from __future__ import annotations


class SkyFilterError(Exception):
    """Base of every error sky_filter_ros raises on purpose."""


class InputError(SkyFilterError, ValueError):
    """One frame that cannot be processed (a malformed message, an unusable array).

    ``kind`` names the failure for counters and throttled warnings: the node publishes
    ``dropped_<kind>`` in its diagnostics.
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class SettingsError(SkyFilterError, ValueError):
    """A setting or parameter value out of its range, of the wrong type, or inconsistent."""


class ModelError(SkyFilterError, ValueError):
    """A model file that cannot be used, with the reason."""


class IncompatibleModel(ModelError):
    """A model whose features this code cannot reproduce under the given settings."""


class DatasetError(SkyFilterError, ValueError):
    """A labelled data set that cannot be read, with the reason."""


class BagError(SkyFilterError):
    """A bag that cannot be processed, with topic and time where a message is at fault."""
