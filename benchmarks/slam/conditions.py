"""The frames each condition of the SLAM benchmark feeds ORB-SLAM3, prepared once per sequence.

- ``raw``: the frames undistorted with OpenCV.
- ``masked`` (and the sweep's ``masked_<setting>_<value>``): each frame through the node's
  pipeline as a robot runs it (the model ``model: auto`` chooses for the camera's frames, the
  node's default parameters but the swept one), its ``~/image_masked``, then undistorted the
  same way.
- ``static``: no model at all: a fixed band over the top of the frame, as large as the
  masked condition's median masked share, filled the same way. What a learned mask must beat
  to earn its cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sky_filter_ros.filter import masked_image
from sky_filter_ros.settings import parameters

from .sequence import Sequence


@dataclass
class Prepared:
    """One condition's frames on disk and what its mask took."""

    name: str
    frames: Path
    masked_share: list[float] = field(default_factory=list)  # per frame, of the whole frame
    settings: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        shares = np.array(self.masked_share) if self.masked_share else np.zeros(1)
        return {"settings": self.settings, "masked_share_median": float(np.median(shares)),
                "masked_share_p90": float(np.percentile(shares, 90))}


def input_kind(image: np.ndarray) -> str:
    """What ``model: auto`` sees: greyscale frames get the mono model."""
    return "mono" if image.ndim == 2 else "colour"


def _write(folder: Path, index: int, image: np.ndarray) -> None:
    cv2.imwrite(str(folder / f"{index:06d}.png"), image)


def prepare_raw(seq: Sequence, out: Path) -> Prepared:
    folder = out / "raw"
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(len(seq.images)):
        _write(folder, i, seq.undistort(seq.read(i)))
    return Prepared("raw", folder, [0.0] * len(seq.images))


def prepare_masked(seq: Sequence, out: Path, name: str = "masked",
                   values: dict[str, Any] | None = None,
                   keep_masks: Path | None = None,
                   gravity: list[Any] | None = None) -> Prepared:
    """The node's ``~/image_masked`` of every frame (in order: the field-of-view vote sees
    them as the node would), undistorted. ``keep_masks``: also write each ``~/mask`` there.
    ``gravity``: each frame's ``elevation.Gravity``, as the node has it from the imu topic
    (for ``camera.orientation: gravity``)."""
    values = dict(values or {})
    first = seq.read(0)
    sky_filter = parameters.build_filter(values, input_kind=input_kind(first))
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    if keep_masks is not None:
        keep_masks.mkdir(parents=True, exist_ok=True)
    prepared = Prepared(name, folder, settings={"model": sky_filter.model.model_id, **values})
    for i in range(len(seq.images)):
        image = first if i == 0 else seq.read(i)
        # the calibration's cy, as the node has it from the camera_info beside the images
        usable = sky_filter.process(image, with_mask=True, with_keypoints=False,
                                    principal_row=float(seq.camera_matrix[1, 2]),
                                    gravity=None if gravity is None else gravity[i]).usable
        assert usable is not None  # the shipped models carry a mask forest
        prepared.masked_share.append(float((usable == 0).mean()))
        if keep_masks is not None:
            _write(keep_masks, i, usable)
        _write(folder, i, seq.undistort(masked_image.apply(image, usable)))
    return prepared


def prepare_static(seq: Sequence, out: Path, share: float) -> Prepared:
    """A fixed band over the top ``share`` of every frame, filled as the masked image is."""
    folder = out / "static"
    folder.mkdir(parents=True, exist_ok=True)
    usable = np.full((seq.height, seq.width), 255, np.uint8)
    usable[:int(round(share * seq.height))] = 0
    for i in range(len(seq.images)):
        _write(folder, i, seq.undistort(masked_image.apply(seq.read(i), usable)))
    return Prepared("static", folder, [share] * len(seq.images),
                    settings={"band_share": round(share, 4)})


def figure(seq: Sequence, masks: Path, path: Path, indices: list[int]) -> Path:
    """Frames of the sequence beside what the masked condition took (sky marked orange)."""
    rows = []
    for i in indices:
        image = seq.read(i)
        bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
        usable = cv2.imread(str(masks / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
        marked = bgr.copy()
        marked[usable == 0] = (0.5 * marked[usable == 0] + [0, 80, 127]).astype(np.uint8)
        cv2.putText(marked, f"frame {i}: {(usable == 0).mean():.0%} masked", (10, 30),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
        rows.append(np.hstack([bgr, marked]))
    picture = np.vstack(rows)
    scale = 1400 / picture.shape[1]
    picture = cv2.resize(picture, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), picture)
    return path


def identical_frames(a: Path, b: Path, indices: list[int]) -> int:
    """How many of these frames are the same, pixel for pixel, in two condition folders."""
    same = 0
    for i in indices:
        x = cv2.imread(str(a / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        y = cv2.imread(str(b / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        same += x is not None and y is not None and np.array_equal(x, y)
    return same
