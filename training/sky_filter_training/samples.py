"""Steps 2 and 3: the sample store read back, balanced by undersampling, and split.

Balancing is per source by default: balancing the pooled set takes its sky examples mostly from
the all-sky camera and its non-sky ones from the car camera, and the model then learns the camera
instead of the sky. By default every source also gives the same number of rows
(:class:`Balancing`), so the source with the most keypoints of one class does not decide what
the model learns about the cameras it has never seen. The default split is by group (a
recording, a run of frames): neighbouring frames are near-duplicates, so a random keypoint
split leaks the validation scenes into training. ``random`` reproduces the source method's
80/20 keypoint split for comparison only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from sky_filter_ros.errors import DatasetError, SettingsError


@dataclass
class Samples:
    """One row per keypoint, every column of the store."""

    x: np.ndarray  # (N, n_all_features) float32, columns of FEATURE_NAMES
    label: np.ndarray  # bool, centre pixel
    sky_share: np.ndarray  # float32
    boundary_distance: np.ndarray  # float32
    image: np.ndarray  # int32 index into image_ids
    image_ids: list[str]
    sources: list[str]  # per image
    groups: list[str]  # per image, "source/group"
    image_paths: list[str]

    def __len__(self) -> int:
        return len(self.label)

    @property
    def source(self) -> np.ndarray:
        return np.asarray(self.sources)[self.image]

    @property
    def group(self) -> np.ndarray:
        return np.asarray(self.groups)[self.image]


def load_store(out_dir: Path, image_ids: list[str] | None = None) -> Samples:
    """Read the per-image sample files (only ``image_ids`` when given, in that order)."""
    files = sorted((out_dir / "samples").glob("*.npz"))
    if image_ids is not None:
        wanted = {i.replace("/", "__") for i in image_ids}
        files = [f for f in files if f.stem in wanted]
    if not files:
        raise FileNotFoundError(f"no sample files in {out_dir / 'samples'}: run extract first")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                          ("x", "label", "sky_share", "boundary_distance", "image")}
    ids, sources, groups, paths = [], [], [], []
    for i, f in enumerate(files):
        with np.load(f) as d:
            for k in ("x", "label", "sky_share", "boundary_distance"):
                parts[k].append(d[k])
            parts["image"].append(np.full(len(d["label"]), i, np.int32))
            ids.append(str(d["image_id"]))
            sources.append(str(d["source"]))
            groups.append(f"{d['source']}/{d['group']}")
            paths.append(str(d["image_path"]))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return Samples(cat["x"], cat["label"].astype(bool), cat["sky_share"],
                   cat["boundary_distance"], cat["image"], ids, sources, groups, paths)


def narrowed(samples: Samples, columns: np.ndarray) -> Samples:
    """The store with only ``columns`` of its features (in that order): a study that holds
    several stores at once keeps the model's columns only, a sixth of the store."""
    return replace(samples, x=np.ascontiguousarray(samples.x[:, columns]))


def concat(first: Samples, second: Samples) -> Samples:
    """Both stores' rows as one store, ``first``'s first; ``second``'s images keep their ids,
    sources and groups (blurred copies of ``first``'s images stay in their groups, so a split
    by group never puts a copy on the other side of its image)."""
    return Samples(np.concatenate([first.x, second.x]),
                   np.concatenate([first.label, second.label]),
                   np.concatenate([first.sky_share, second.sky_share]),
                   np.concatenate([first.boundary_distance, second.boundary_distance]),
                   np.concatenate([first.image, second.image + len(first.image_ids)]),
                   first.image_ids + second.image_ids, first.sources + second.sources,
                   first.groups + second.groups, first.image_paths + second.image_paths)


def check_copies(store: Samples, other: Samples, name: str) -> None:
    """SettingsError unless ``other`` holds copies of ``store``'s images only, in their
    sources and groups: a copy of an image the split does not know could land on either side."""
    known = dict(zip(store.image_ids, zip(store.sources, store.groups, strict=True),
                     strict=True))
    for image_id, source, group in zip(other.image_ids, other.sources, other.groups,
                                       strict=True):
        if known.get(image_id) != (source, group):
            raise SettingsError(f"{name} holds {image_id} ({group}), which the sample store "
                                "does not: extract both from the same data")


@dataclass(frozen=True)
class TrainingPool:
    """What fits draw their rows from: the sample store, and after its rows the ``copies``
    (blurred copies of its images, ``sky-filter-train extract --degrade random-blur``) when
    given, so that the store's row indices hold in ``samples``. Made once per command: the
    concatenation copies both stores."""

    store: Samples
    copies: Samples | None
    samples: Samples

    def rows(self, rows: np.ndarray) -> np.ndarray:
        """``rows`` of the store and every row of the copies of their images: a fit trains on
        the copies of its own training images only, so a copy never scores its own image's
        fit."""
        if self.copies is None:
            return rows
        trained = [self.store.image_ids[i] for i in np.unique(self.store.image[rows])]
        copies = self.copies
        mine = np.flatnonzero(np.isin(np.asarray(copies.image_ids)[copies.image], trained))
        return np.concatenate([rows, len(self.store) + mine])


def training_pool(store: Samples, copies: Samples | None = None) -> TrainingPool:
    return TrainingPool(store, copies, store if copies is None else concat(store, copies))


def balance(samples: Samples, rows: np.ndarray, per_class: int | None = None,
            per_source: bool = True, seed: int = 0, equal_sources: bool = False,
            small_source_rows: int = 0) -> np.ndarray:
    """Row indices with equal sky and non-sky counts (per source by default), undersampled.

    ``per_class``: rows per class (per source when ``per_source``); default as many as the
    smaller class allows, capped at 1,000,000. ``equal_sources`` (with ``per_source``): every
    source gives as many rows per class as the source with the fewest examples of a class has
    (still capped by ``per_class``); a source without one of the classes is left out of that
    minimum, as it is of the balanced rows, and so is a source with fewer than
    ``small_source_rows`` (it gives all it has), unless every source is that small. The default
    0 lets every source set the count: a few labelled frames of a user's own camera then weigh
    as much as each other source, which is what makes them count (``sky-filter-train few-shot
    --small-source-rows``: with 2,000, five upward fisheye frames bought 0.004 where they buy
    0.036; docs/training-your-own-camera.md).
    """
    rng = np.random.default_rng(seed)
    rows = np.asarray(rows)
    strata = samples.source[rows] if per_source else np.zeros(len(rows), dtype="<U1")
    classes = []
    for stratum in np.unique(strata):
        r = rows[strata == stratum]
        classes.append((r[samples.label[r]], r[~samples.label[r]]))
    cap = per_class or 1_000_000
    if equal_sources and per_source:
        counts = [min(len(sky), len(ground)) for sky, ground in classes if len(sky) and len(ground)]
        large = [c for c in counts if c >= small_source_rows]
        cap = min([cap, *(large or counts)])
    picked = []
    for sky, ground in classes:
        k = min(len(sky), len(ground), cap)
        if k == 0:
            continue
        picked += [rng.choice(sky, k, replace=False), rng.choice(ground, k, replace=False)]
    if not picked:
        raise DatasetError("no class has examples to balance")
    return np.sort(np.concatenate(picked))


@dataclass(frozen=True)
class Balancing:
    """How the training rows are undersampled: the one setting every fit of a run shares (the
    model, each left-out fold, each compared feature set, the mask's keypoint judges), so their
    figures compare the same recipe.

    ``equal_sources`` is the default because it is what carries over to a camera left out of
    training: with each source's own count the all-sky imager and the car camera, with the most
    rows of both classes, outweigh the sources with few sky keypoints, and the forests fit their
    look (research/notes/accuracy-studies.md gives the left-out figures of both recipes).
    """

    per_class: int | None = None
    per_source: bool = True
    equal_sources: bool = True
    small_source_rows: int = 0

    def rows(self, samples: Samples, rows: np.ndarray, seed: int) -> np.ndarray:
        return balance(samples, rows, self.per_class, per_source=self.per_source, seed=seed,
                       equal_sources=self.equal_sources,
                       small_source_rows=self.small_source_rows)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, object] | None) -> Balancing:
        """From a model file's ``training_data.balancing``; a file without it was trained with
        each source's own count (the recipe before equal sources), capped at 10,000; one
        without ``small_source_rows`` let every source set the equal count, as 0 does."""
        if not values:
            return cls(per_class=10_000, equal_sources=False)
        return cls(per_class=values.get("per_class"),  # type: ignore[arg-type]
                   per_source=bool(values.get("per_source", True)),
                   equal_sources=bool(values.get("equal_sources", False)),
                   small_source_rows=int(values.get("small_source_rows", 0)))  # type: ignore[call-overload]


def held_out_groups(sources: Sequence[str] | np.ndarray, groups: Sequence[str] | np.ndarray,
                    validation_share: float = 0.34,
                    seed: int = 0) -> set[str]:
    """The validation groups: per source, whole groups (one entry per image in ``sources`` /
    ``groups``) are held out until about ``validation_share`` of its images are (at least one)."""
    rng = np.random.default_rng(seed)
    validation_groups: set[str] = set()
    sources, groups = np.asarray(sources), np.asarray(groups)
    for source in np.unique(sources):
        names, counts = np.unique(groups[sources == source], return_counts=True)
        if len(names) < 2:
            raise DatasetError(f"source {source} has one group only: it cannot be split by "
                               "group; name its images by recording (run1_0001.png, "
                               "run2_0001.png) or give a manifest.tsv with a group column")
        order = rng.permutation(len(names))
        taken = 0
        for j in order:
            if taken and (taken + counts[j]) / counts.sum() > validation_share + 1e-9:
                break
            validation_groups.add(str(names[j]))
            taken += counts[j]
            if taken / counts.sum() >= validation_share:
                break
    return validation_groups


def group_split(samples: Samples, validation_share: float = 0.34,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Train / validation rows with no group on both sides (:func:`held_out_groups`)."""
    validation_groups = held_out_groups(samples.sources, samples.groups, validation_share, seed)
    in_validation = np.isin(samples.group, list(validation_groups))
    return np.flatnonzero(~in_validation), np.flatnonzero(in_validation)


def random_split(samples: Samples, validation_share: float = 0.2,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The source method's random keypoint split (leaks scenes; for comparison only)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(samples))
    n_val = int(round(len(samples) * validation_share))
    return np.sort(order[n_val:]), np.sort(order[:n_val])
