"""Blurred and re-exposed copies of labelled frames: what a robot's camera gives that the
training data lacks.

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

Exposure: ``exposure:GAIN`` scales the light each pixel received by GAIN (in linear light, the
frame taken as sRGB-like gamma 2.2) and clips at 255, as a camera with a longer exposure does;
``random-exposure`` gives each image its own gain, log-uniform over 1/3 to 3. Why: which regions
a camera clips is its exposure's choice, not the scene's. CamVid's car camera clips its sky
(43% of its sky pixels are 250 or more, 1% of the rest), so a model trained on it learns that a
flat clipped region is sky; the KITTI car camera exposes for the road and clips its sunlit white
house fronts (91% of a facade's pixels at 255) while its sky stays near 207. Copies at other
exposures put clipped regions on both sides of the label.

Colour: ``random-colour`` gives each image another camera's colour rendering: its own white
balance (red and blue gains against green, each log-uniform over 1/1.3 to 1.3, in linear
light) and its own saturation (log-uniform over 0.7 to 1.4, about the frame's grey), clipped
at 255. Why: a camera left out of training differs first in how it renders colour, and the
colour and brightness columns (a keypoint's brightness against the frame's, its blue channel)
hold most of the shipped forest's importance (the training report).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from sky_filter_ros.errors import SettingsError

KINDS = ("gauss", "motion", "random-blur", "exposure", "random-exposure", "random-colour")
#: the training copies' ranges (``random-blur``): about what a robot's frames hold, from a
#: slightly soft lens to a turn during the exposure
RANDOM_SIGMA = (0.6, 1.8)
RANDOM_LENGTH = (5, 13)
MAX_SIGMA = 20.0
MAX_LENGTH = 101
#: ``random-exposure``'s range of gains: about a camera's auto exposure swinging between a
#: bright sky and a dark street
RANDOM_GAIN = (1.0 / 3.0, 3.0)
MAX_GAIN = 16.0
GAMMA = 2.2
#: ``random-colour``'s ranges: red and blue gains against green (a white balance), and the
#: saturation's factor
RANDOM_BALANCE = (1.0 / 1.3, 1.3)
RANDOM_SATURATION = (0.7, 1.4)


@dataclass(frozen=True)
class Degradation:
    """One way to degrade a frame; ``amount`` is the sigma, the length or the gain (0 for the
    random kinds)."""

    kind: str
    amount: float = 0.0

    @classmethod
    def parse(cls, spec: str) -> Degradation:
        """SettingsError naming the accepted forms for anything else."""
        kind, _, value = spec.strip().partition(":")
        try:
            if kind in ("random-blur", "random-exposure", "random-colour") and not value:
                return cls(kind)
            if kind == "exposure" and 1.0 / MAX_GAIN <= float(value) <= MAX_GAIN:
                return cls(kind, float(value))
            if kind == "gauss" and 0 < float(value) <= MAX_SIGMA:
                return cls(kind, float(value))
            if kind == "motion" and 2 <= int(value) <= MAX_LENGTH:
                return cls(kind, float(int(value)))
        except ValueError:
            pass
        raise SettingsError(f"--degrade: gauss:SIGMA (0 < SIGMA <= {MAX_SIGMA:g}), "
                            f"motion:LENGTH (2 <= LENGTH <= {MAX_LENGTH}), random-blur, "
                            f"exposure:GAIN ({1 / MAX_GAIN:g} <= GAIN <= {MAX_GAIN:g}) or "
                            f"random-exposure or random-colour, got {spec!r}")

    @property
    def spec(self) -> str:
        return self.kind if self.kind.startswith("random-") else f"{self.kind}:{self.amount:g}"

    def apply(self, image: np.ndarray, key: str) -> np.ndarray:
        """The degraded copy of ``image``; ``key`` (the image's id) seeds the random kinds, so
        every run makes the same copy of the same image."""
        if self.kind == "gauss":
            return gaussian(image, self.amount)
        if self.kind == "motion":
            return motion(image, int(self.amount), 0.0)
        if self.kind == "exposure":
            return exposure(image, self.amount)
        rng = np.random.default_rng(zlib.crc32(key.encode()))
        if self.kind == "random-exposure":
            return exposure(image, float(np.exp(rng.uniform(*np.log(RANDOM_GAIN)))))
        if self.kind == "random-colour":
            red, blue, saturation = np.exp(rng.uniform(*np.log([RANDOM_BALANCE, RANDOM_BALANCE,
                                                                RANDOM_SATURATION]).T))
            return colour(image, float(red), float(blue), float(saturation))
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


def exposure(image: np.ndarray, gain: float) -> np.ndarray:
    """``image`` as the same camera would give it with ``gain`` times the light: scaled in
    linear light and clipped at 255 (one lookup table, so any uint8 layout)."""
    levels = np.arange(256) / 255.0
    table = np.clip(gain * levels ** GAMMA, 0.0, 1.0) ** (1.0 / GAMMA)
    return cv2.LUT(image, np.round(255.0 * table).astype(np.uint8))


def colour(image: np.ndarray, red: float, blue: float, saturation: float) -> np.ndarray:
    """``image`` (BGR, or grey: returned as it is) rendered with red and blue gains against
    green and its saturation scaled about each pixel's grey, in linear light, clipped at 255."""
    if image.ndim != 3 or image.shape[2] != 3:
        return image
    linear = (image.astype(np.float32) / 255.0) ** GAMMA * np.array([blue, 1.0, red], np.float32)
    grey = linear @ np.array([0.114, 0.587, 0.299], np.float32)
    linear = grey[..., None] + saturation * (linear - grey[..., None])
    out = np.clip(linear, 0.0, 1.0) ** (1.0 / GAMMA)
    return np.round(255.0 * out).astype(np.uint8)
