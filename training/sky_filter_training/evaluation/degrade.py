"""Blurred copies of labelled frames: what a robot's camera gives that the training data lacks.

Why: the training photos are sharp (most are datasets' downscaled frames), while a robot's
frames are often soft: motion blur while it turns, a lens out of focus or soft towards its rim,
a frame scaled up by a driver. The edge-sharpness columns (:mod:`sky_filter_ros.filter.sharpness`)
read softness as sky, so a blurred frame loses far more of its non-sky keypoints than a sharp
one. ``sky-filter-train extract --degrade SPEC`` stores the features of degraded copies, to
score a model on them (``sky-filter-train blur``) or to train on them (the ``random-blur``
copies, one per image, each with its own blur).

Specs: ``gauss:SIGMA`` (Gaussian blur, sigma in pixels), ``motion:LENGTH`` (a horizontal
motion blur, LENGTH pixels long), ``random-blur`` (per image, from a seed made of its id: half
of the images a Gaussian of sigma 0.6 to 1.8, the others a motion blur of 5 to 13 pixels at any
angle). The sky mask is left as it is: blur moves no object.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from sky_filter_ros.errors import SettingsError

KINDS = ("gauss", "motion", "random-blur")
#: the training copies' ranges (``random-blur``): about what a robot's frames hold, from a
#: slightly soft lens to a turn during the exposure
RANDOM_SIGMA = (0.6, 1.8)
RANDOM_LENGTH = (5, 13)
MAX_SIGMA = 20.0
MAX_LENGTH = 101


@dataclass(frozen=True)
class Degradation:
    """One way to blur a frame; ``amount`` is the sigma or the length (0 for ``random-blur``)."""

    kind: str
    amount: float = 0.0

    @classmethod
    def parse(cls, spec: str) -> Degradation:
        """SettingsError naming the accepted forms for anything else."""
        kind, _, value = spec.strip().partition(":")
        try:
            if kind == "random-blur" and not value:
                return cls(kind)
            if kind == "gauss" and 0 < float(value) <= MAX_SIGMA:
                return cls(kind, float(value))
            if kind == "motion" and 2 <= int(value) <= MAX_LENGTH:
                return cls(kind, float(int(value)))
        except ValueError:
            pass
        raise SettingsError(f"--degrade: gauss:SIGMA (0 < SIGMA <= {MAX_SIGMA:g}), "
                            f"motion:LENGTH (2 <= LENGTH <= {MAX_LENGTH}) or random-blur, "
                            f"got {spec!r}")

    @property
    def spec(self) -> str:
        return self.kind if self.kind == "random-blur" else f"{self.kind}:{self.amount:g}"

    def apply(self, image: np.ndarray, key: str) -> np.ndarray:
        """The degraded copy of ``image``; ``key`` (the image's id) seeds ``random-blur``, so
        every run makes the same copy of the same image."""
        if self.kind == "gauss":
            return gaussian(image, self.amount)
        if self.kind == "motion":
            return motion(image, int(self.amount), 0.0)
        rng = np.random.default_rng(zlib.crc32(key.encode()))
        if rng.random() < 0.5:
            return gaussian(image, float(rng.uniform(*RANDOM_SIGMA)))
        length = int(rng.integers(RANDOM_LENGTH[0], RANDOM_LENGTH[1] + 1))
        return motion(image, length, float(rng.uniform(0.0, 180.0)))


def gaussian(image: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT_101)


def motion_kernel(length: int, angle_degrees: float) -> np.ndarray:
    """A line of ``length`` pixels through the kernel's centre at ``angle_degrees`` from the
    horizontal, summing to 1: the blur of a camera turning during the exposure."""
    kernel = np.zeros((length, length), np.float32)
    centre = (length - 1) / 2.0
    half = centre * np.array([np.cos(np.radians(angle_degrees)),
                              np.sin(np.radians(angle_degrees))])
    start = tuple(int(round(c)) for c in (centre - half[0], centre - half[1]))
    end = tuple(int(round(c)) for c in (centre + half[0], centre + half[1]))
    cv2.line(kernel, start, end, 1.0, 1)
    return kernel / kernel.sum()


def motion(image: np.ndarray, length: int, angle_degrees: float) -> np.ndarray:
    return cv2.filter2D(image, -1, motion_kernel(length, angle_degrees),
                        borderType=cv2.BORDER_REFLECT_101)
