"""Readers that turn labelled image collections into (image, sky mask, void mask) items.

Three layouts are read: a mask folder (``images/`` + ``sky_masks/`` [+ ``void_masks/``], with an
optional ``manifest.tsv`` naming a source and a group per image, as in ``shared/data``),
semantic label images with a configurable sky class id (Cityscapes, CamVid), and WoodScape
(``rgb_images/`` + ``instance_annotations/*.json``), whose released label images have no sky
class, so its sky polygons are rasterised here.

A reader yields every item it can and names every one it skips, with the reason; an empty set
is an error, not an empty model.
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.errors import DatasetError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class LabelledImage:
    """One image with how to load its labels; loading is deferred so extraction can stream."""

    image_id: str
    source: str
    group: str
    image_path: Path
    load_labels: Callable[[tuple[int, int]], tuple[np.ndarray, np.ndarray | None]] = field(
        compare=False, repr=False)

    def load(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """BGR image, boolean sky mask, boolean void mask (or None); DatasetError if unusable."""
        image = cv2.imread(str(self.image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{self.image_path}: unreadable image")
        sky, void = self.load_labels(image.shape[:2])
        return image, sky, void


@dataclass
class Collection:
    items: list[LabelledImage]
    skipped: list[tuple[str, str]]  # (file, reason)

    def check_not_empty(self, where: str) -> None:
        if not self.items:
            reasons = "; ".join(f"{f}: {r}" for f, r in self.skipped[:5])
            raise DatasetError(f"no usable labelled images in {where}" +
                               (f" (skipped: {reasons})" if reasons else ""))


def _read_mask(path: Path, shape: tuple[int, int], what: str) -> np.ndarray:
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise DatasetError(f"{path}: unreadable {what}")
    if mask.ndim == 3:
        mask = mask[:, :, 0]
    if mask.shape != shape:
        raise DatasetError(f"{path}: {what} is {mask.shape[1]}x{mask.shape[0]}, the image "
                           f"{shape[1]}x{shape[0]}")
    return mask


def _find_by_stem(folder: Path, stem: str) -> Path | None:
    for suffix in IMAGE_SUFFIXES:
        candidate = folder / f"{stem}{suffix}"
        if candidate.exists():
            return candidate
    return None


def images_in(folder: Path) -> list[Path]:
    """The image files of a folder, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _group_from_name(stem: str) -> str:
    """A fallback group when there is no manifest: the stem without its trailing frame number."""
    base = re.sub(r"[_-]?\d+$", "", stem)
    return base or "all"


def mask_folder(root: str | Path, source: str | None = None) -> Collection:
    """One folder with images/ and sky_masks/ (255 = sky) and optional void_masks/."""
    root = Path(root)
    images_dir, sky_dir, void_dir = root / "images", root / "sky_masks", root / "void_masks"
    if not images_dir.is_dir() or not sky_dir.is_dir():
        raise DatasetError(f"{root} needs images/ and sky_masks/ folders")
    source = source or root.name
    items, skipped = [], []
    for image_path in images_in(images_dir):
        sky_path = _find_by_stem(sky_dir, image_path.stem)
        if sky_path is None:
            skipped.append((str(image_path), "no sky mask"))
            continue
        void_path = _find_by_stem(void_dir, image_path.stem) if void_dir.is_dir() else None
        items.append(LabelledImage(f"{source}/{image_path.stem}", source,
                                   _group_from_name(image_path.stem), image_path,
                                   _mask_loader(sky_path, void_path)))
    return Collection(items, skipped)


def _mask_loader(sky_path: Path, void_path: Path | None):
    def load(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None]:
        sky = _read_mask(sky_path, shape, "sky mask") > 127
        void = None if void_path is None else _read_mask(void_path, shape, "void mask") > 127
        return sky, void
    return load


def manifest(path: str | Path) -> Collection:
    """A manifest.tsv (source, stem, image, sky_mask, void_mask, camera, group) and its files."""
    path = Path(path)
    root = path.parent
    items, skipped = [], []
    with path.open(newline="") as f:
        for row in csv.DictReader(f, delimiter="\t"):
            try:
                image_path = root / row["image"]
                sky_path = root / row["sky_mask"]
            except KeyError as exc:
                raise DatasetError(f"{path}: manifest lacks column {exc}") from exc
            if not image_path.exists():
                skipped.append((str(image_path), "image file missing"))
                continue
            if not sky_path.exists():
                skipped.append((str(image_path), "sky mask missing"))
                continue
            void_path = root / row["void_mask"] if row.get("void_mask") else None
            items.append(LabelledImage(f"{row['source']}/{row['stem']}", row["source"],
                                       row.get("group") or _group_from_name(row["stem"]),
                                       image_path, _mask_loader(sky_path, void_path)))
    return Collection(items, skipped)


def semantic_labels(images_dir: str | Path, labels_dir: str | Path, sky_class: int,
                    void_classes: tuple[int, ...] = (), source: str = "semantic") -> Collection:
    """Images with per-pixel class-id label images (same stem), e.g. Cityscapes sky = 23."""
    images_dir, labels_dir = Path(images_dir), Path(labels_dir)
    items, skipped = [], []
    for image_path in images_in(images_dir):
        label_path = _find_by_stem(labels_dir, image_path.stem)
        if label_path is None:
            skipped.append((str(image_path), "no label image"))
            continue

        def load(shape, label_path=label_path):
            labels = _read_mask(label_path, shape, "label image")
            void = np.isin(labels, void_classes) if void_classes else None
            return labels == sky_class, void
        items.append(LabelledImage(f"{source}/{image_path.stem}", source,
                                   _group_from_name(image_path.stem), image_path, load))
    return Collection(items, skipped)


def rasterise_woodscape_sky(annotation: dict, shape: tuple[int, int]) -> np.ndarray:
    """The sky mask of one WoodScape instance annotation, objects painted in z-order.

    The file is ``{"<name>": {"annotation": [{"id", "tags": [class], "z_order",
    "segmentation": [[x, y], ...]}, ...], "image_width", "image_height"}}``. Every polygon is
    painted in ascending ``z_order`` (higher = in front), sky as 1 and anything else as 0, so the
    mask is sky exactly where sky is the front-most class.
    """
    try:
        objects = annotation[next(iter(annotation))]["annotation"]
    except (StopIteration, KeyError, TypeError) as exc:
        raise DatasetError(f"not a WoodScape instance annotation: {exc}") from exc
    canvas = np.zeros(shape, np.uint8)
    ordered = sorted(enumerate(objects), key=lambda io: (io[1].get("z_order", 0), io[0]))
    for _, obj in ordered:
        tags = obj.get("tags") or []
        points = np.asarray(obj.get("segmentation") or [], np.float64)
        if points.ndim != 2 or len(points) < 3:
            continue
        polygon = np.round(points).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(canvas, [polygon], 255 if tags[:1] == ["sky"] else 0)
    return canvas > 0


def woodscape(root: str | Path, source: str = "woodscape") -> Collection:
    """WoodScape: rgb_images/<name>.png with instance_annotations/<name>.json."""
    root = Path(root)
    images_dir, ann_dir = root / "rgb_images", root / "instance_annotations"
    if not images_dir.is_dir() or not ann_dir.is_dir():
        raise DatasetError(f"{root} needs rgb_images/ and instance_annotations/")
    items, skipped = [], []
    for image_path in images_in(images_dir):
        ann_path = ann_dir / f"{image_path.stem}.json"
        if not ann_path.exists():
            skipped.append((str(image_path), "no instance annotation"))
            continue

        def load(shape, ann_path=ann_path):
            try:
                annotation = json.loads(ann_path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise DatasetError(f"{ann_path}: unreadable annotation: {exc}") from exc
            return rasterise_woodscape_sky(annotation, shape), None
        # WoodScape names are <frame>_<camera>.png: the camera (FV, MVL, ...) is the group
        group = image_path.stem.rsplit("_", 1)[-1] if "_" in image_path.stem else "all"
        items.append(LabelledImage(f"{source}/{image_path.stem}", source, group, image_path, load))
    return Collection(items, skipped)


def is_labelled(path: Path) -> bool:
    """Whether ``open_any`` finds labelled data at ``path`` (else it is a plain image folder)."""
    return (path.is_file() and path.suffix == ".tsv") or (path / "manifest.tsv").exists() \
        or (path / "images").is_dir() or (path / "rgb_images").is_dir() \
        or any((p / "images").is_dir() for p in path.iterdir() if p.is_dir())


def open_any(path: str | Path) -> Collection:
    """Pick the reader from what is at ``path``: a manifest file, a folder with one, a mask
    folder, a WoodScape folder, or a folder of mask folders."""
    path = Path(path)
    if path.is_file() and path.suffix == ".tsv":
        col = manifest(path)
    elif (path / "manifest.tsv").exists():
        col = manifest(path / "manifest.tsv")
    elif (path / "images").is_dir():
        col = mask_folder(path)
    elif (path / "rgb_images").is_dir():
        col = woodscape(path)
    elif path.is_dir():
        parts = [mask_folder(p) for p in sorted(path.iterdir()) if (p / "images").is_dir()]
        col = Collection([i for c in parts for i in c.items], [s for c in parts for s in c.skipped])
    else:
        raise DatasetError(f"{path}: no labelled data found (want a manifest.tsv, images/ + "
                           "sky_masks/, or rgb_images/ + instance_annotations/)")
    col.check_not_empty(str(path))
    return col


def open_all(paths: Sequence[str | Path]) -> Collection:
    """Several labelled data sets as one (``shared/data`` and a folder of a user's own camera):
    each read by :func:`open_any`. A source name that two of them use is refused: training and
    leave-one-source-out would take two cameras for one."""
    parts = [open_any(p) for p in paths]
    seen: dict[str, str] = {}
    for path, part in zip(paths, parts, strict=True):
        for source in {i.source for i in part.items}:
            if source in seen and seen[source] != str(path):
                raise DatasetError(f"source {source!r} is in both {seen[source]} and {path}: "
                                   "rename one (its folder name, or its manifest column)")
            seen[source] = str(path)
    return Collection([i for c in parts for i in c.items], [s for c in parts for s in c.skipped])


def iter_sources(items: list[LabelledImage]) -> Iterator[str]:
    yield from sorted({i.source for i in items})


class _BagFrame:
    """One frame of a bag with its sky mask file: the interface evaluation reads from items."""

    def __init__(self, image_id: str, source: str, image: np.ndarray, mask_path: Path) -> None:
        self.image_id, self.source, self.group = image_id, source, source
        self._image, self._mask_path = image, mask_path

    def load(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        shape = (int(self._image.shape[0]), int(self._image.shape[1]))
        return self._image, _read_mask(self._mask_path, shape, "sky mask") > 127, None


def bag_frames(frames: Iterable[tuple[int, np.ndarray]], masks: str | Path,
               bag_name: str) -> list[_BagFrame]:
    """The frames of a bag that have a sky mask in ``masks`` named <stamp ns>.png or
    <index>.png (index counted from 0, zero-padded to 6 digits or not); frames without one are
    skipped. ``frames`` are (stamp ns, image) in bag order: the caller reads the bag, so this
    layer needs no ROS."""
    masks = Path(masks)
    items = []
    for i, (stamp, image) in enumerate(frames):
        for name in (f"{stamp}.png", f"{i:06d}.png", f"{i}.png"):
            if (masks / name).exists():
                bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image
                items.append(_BagFrame(f"{bag_name}/{stamp}", bag_name, bgr, masks / name))
                break
    if not items:
        raise DatasetError(f"no frame of {bag_name} has a mask in {masks}")
    return items
