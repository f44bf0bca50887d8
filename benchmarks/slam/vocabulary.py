"""A DBoW2 ORB vocabulary in ORB-SLAM3's text format, built from one's own images.

ORB-SLAM3 needs a bag-of-words vocabulary to initialise, relocalise and close loops. The
official ``ORBvoc.txt`` cannot be fetched here, so the SLAM benchmark builds one: ORB
descriptors of real images (the labelled photos of ``shared/data`` by default), clustered by a
hierarchical k-medians on Hamming distance with k-means++ seeding (DBoW2's own recipe), with an
inverse document frequency weight per word. Seeded, so the same images give the same file.
``--vocabulary`` of ``scripts/slam_eval.sh`` takes the official file instead where one has it.

Text format (DBoW2 ``loadFromTextFile`` as ORB-SLAM3 reads it): a header ``k L scoring
weighting`` (0 0: L1 norm, TF-IDF), then one line per node after the root, parents first:
``parent is_leaf d0 .. d31 weight``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

K, LEVELS = 10, 6
#: six levels, as the official vocabulary: ORB-SLAM3 groups the features it matches by their
#: node four levels above the words, so with five levels all fell into ten groups and its
#: matching between keyframes starved (on the KITTI drive every raw run lost track within
#: 4 s; with six, 3 of 3 tracked 248 of 249 frames)
#: descriptors per image and in all: every ORB descriptor of the 846 photos of shared/data;
#: about five minutes here, a 100 MB file
PER_IMAGE, MOST = 2000, 1_200_000


def descriptors(images: Iterable[Path], n_features: int = 2000,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """ORB descriptors (N, 32) uint8 of these images and the index of the image of each."""
    orb = cv2.ORB_create(nfeatures=n_features)
    rng = np.random.default_rng(seed)
    out, owner = [], []
    for i, path in enumerate(images):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            continue
        _, d = orb.detectAndCompute(grey, None)
        if d is None:
            continue
        if len(d) > PER_IMAGE:
            d = d[rng.choice(len(d), PER_IMAGE, replace=False)]
        out.append(d)
        owner.append(np.full(len(d), i, np.int32))
    if not out:
        raise ValueError("no ORB descriptors in the given images")
    d, o = np.concatenate(out), np.concatenate(owner)
    if len(d) > MOST:
        keep = rng.choice(len(d), MOST, replace=False)
        d, o = d[keep], o[keep]
    return d, o


def _hamming(bits: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, k) Hamming distances between unpacked bit rows (float32 0/1)."""
    return (bits.sum(1, keepdims=True) + centres.sum(1)[None, :]
            - 2.0 * bits @ centres.T)


def _kmedians(bits: np.ndarray, k: int, rng: np.random.Generator,
              iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Centres (k, 256) and the label of each row: k-means++ seeding, majority-bit centres."""
    centres = [bits[rng.integers(len(bits))]]
    nearest = _hamming(bits, centres[0][None, :])[:, 0]
    for _ in range(1, k):
        weight = nearest ** 2
        total = weight.sum()
        pick = rng.choice(len(bits), p=weight / total) if total > 0 else rng.integers(len(bits))
        centres.append(bits[pick])
        nearest = np.minimum(nearest, _hamming(bits, bits[pick][None, :])[:, 0])
    c = np.stack(centres)
    labels = np.zeros(len(bits), np.int64)
    for it in range(iterations):
        new = _hamming(bits, c).argmin(1)
        if it and np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            members = bits[labels == j]
            if len(members):
                c[j] = (members.mean(0) >= 0.5).astype(np.float32)
    return c, labels


def build(descs: np.ndarray, owner: np.ndarray, k: int = K, levels: int = LEVELS,
          seed: int = 0) -> list[tuple[int, bool, np.ndarray, float]]:
    """The vocabulary tree as (parent, is_leaf, descriptor, weight) per node after the root,
    parents before children (breadth first, as DBoW2 writes it)."""
    rng = np.random.default_rng(seed)
    bits = np.unpackbits(descs, axis=1).astype(np.float32)
    n_images = len(np.unique(owner))
    nodes: list[tuple[int, bool, np.ndarray, float]] = []
    queue: list[tuple[int, np.ndarray, int]] = [(0, np.arange(len(bits)), 0)]  # parent id, rows
    while queue:
        parent, rows, depth = queue.pop(0)
        if len(rows) <= k:  # DBoW2: each descriptor its own child
            centres, labels = bits[rows], np.arange(len(rows))
        else:
            centres, labels = _kmedians(bits[rows], k, rng)
        for j in range(len(centres)):
            members = rows[labels == j]
            if len(members) == 0:
                continue
            leaf = depth + 1 >= levels or len(members) == 1
            descriptor = np.packbits(centres[j].astype(np.uint8))
            weight = 0.0
            if leaf:  # inverse document frequency over the training images
                weight = math.log(n_images / len(np.unique(owner[members])))
            nodes.append((parent, leaf, descriptor, weight))
            if not leaf:
                queue.append((len(nodes), members, depth + 1))
    return nodes


def write(path: Path, nodes: list[tuple[int, bool, np.ndarray, float]], k: int = K,
          levels: int = LEVELS) -> None:
    """The ORB-SLAM3 text file; no newline after the last node (its reader would take an
    empty line for one more node)."""
    lines = [f"{k} {levels} 0 0"]
    lines += [f"{p} {int(leaf)} {' '.join(str(int(b)) for b in d)} {w:.6f}"
              for p, leaf, d, w in nodes]
    tmp = path.with_suffix(".part")
    tmp.write_text("\n".join(lines))
    tmp.replace(path)


def ensure(path: Path, images: list[Path], seed: int = 0) -> Path:
    """The vocabulary at ``path``, built from ``images`` unless it is there already."""
    if path.is_file() and path.stat().st_size > 0:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    descs, owner = descriptors(images, seed=seed)
    write(path, build(descs, owner, seed=seed))
    return path
