"""The model file: tree-ensemble node arrays plus metadata, written, verified and evaluated here.

Why not a pickled scikit-learn estimator: it does not survive a change of scikit-learn version
(the robot has 1.4 from apt, a workstation may have 1.6), and unpickling it runs code named by the
file. The file holds only plain data: a dict of str, int, float, bytes, lists and dicts, written
with ``joblib.dump``. :func:`load` reads it with an unpickler that refuses every global, so no
file can make it import or call anything; a SHA-256 over the canonical content, stored beside it
in the file, catches a truncated, corrupted or edited file.

Inference walks the trees in the compiled kernel ``_forest_kernel`` (C, built with the
package; 4x faster) or, where it is not built, in numpy, all trees at once level by level; both
give the same probabilities bit for bit (``test/test_model_file.py`` holds them to it), and both
reproduce scikit-learn's ``predict_proba`` exactly, because thresholds are stored rounded down
to float32 (``x <= t64`` equals ``x <= floor32(t64)`` for a float32 ``x``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import joblib
import numpy as np

from sky_filter_ros.errors import ModelError

try:  # the compiled walk; absent when the package was installed without a C compiler
    from sky_filter_ros.filter import _forest_kernel
except ImportError:  # pragma: no cover - exercised where the extension is not built
    _forest_kernel = None  # type: ignore[assignment]

__all__ = ["ModelError", "ModelFile", "TreeEnsemble", "from_trees", "load", "save",
           "with_mask"]

FILE_FORMAT = "sky_filter_ros.model"  # the file format's name, fixed (not the module path)
FILE_FORMAT_VERSION = 1
#: array-name prefix of the optional mask forest (a file without one is still format 1)
MASK_PREFIX = "mask."
KINDS = ("mean_probability", "logit_sum")


#: the most slots the complete layout of one ensemble may take (16 MB); the largest forest the
#: training search proposes (32 trees of depth 10) takes 65536; deeper ensembles walk the pointers
MAX_LAYOUT_SLOTS = 2**20


@dataclass(frozen=True)
class _CompleteLayout:
    """Every tree padded to a complete binary tree of the ensemble's depth, heap-numbered.

    Tree ``t`` holds slots ``base[t] + 1 .. base[t] + 2**(depth + 1) - 1`` with its root at
    ``base[t] + 1``; the children of slot ``g`` are ``2 * g - base[t]`` and that ``+ 1``, so a
    level of the walk is a shift and two additions instead of a lookup of the child. A leaf
    above the last level passes every sample to its left (threshold +inf) down to the slot
    that holds its value.
    """

    feature: np.ndarray  # (T * S,) int32
    threshold: np.ndarray  # (T * S,) float32
    value: np.ndarray  # (T * S,) float64
    base: np.ndarray  # (T, 1) int32


#: which walk predict_proba uses: "compiled" when the kernel is built, else "numpy"
WALK = "compiled" if _forest_kernel is not None else "numpy"


@dataclass
class TreeEnsemble:
    """All trees of a forest or a boosted ensemble in one set of flat node arrays (the file's
    form).

    Nodes are laid out so that a node's right child is ``left + 1``; a leaf is its own left
    child with a threshold of +inf. Inference walks a complete-tree copy of these arrays
    (:class:`_CompleteLayout`), built on first use.
    """

    kind: str
    feature: np.ndarray  # (M,) int32
    threshold: np.ndarray  # (M,) float32
    left: np.ndarray  # (M,) int32
    value: np.ndarray  # (M,) float64, leaf outputs
    roots: np.ndarray  # (T,) int32
    depth: int
    baseline: float = 0.0
    n_features: int = 0
    _complete: _CompleteLayout | None = field(default=None, init=False, repr=False,
                                              compare=False)

    def predict_proba(self, x: np.ndarray, walk: str = WALK) -> np.ndarray:
        """P(sky) per row of ``x`` (N, n_features).

        ``walk``: "compiled" or "numpy" (the same result; the tests compare them)."""
        x = np.asarray(x, dtype=np.float32)
        n = len(x)
        if n == 0:
            return np.zeros(0, np.float32)
        if x.ndim != 2 or x.shape[1] != self.n_features:
            raise ModelError(f"model reads {self.n_features} features, got shape {x.shape}")
        if n * max(self.n_features, 1) >= 2**31:
            raise ModelError(f"{n} rows are too many for one call; split them")
        xt = np.ascontiguousarray(x.T)  # feature-major: no copy from feature_matrix's layout
        layout = self.complete_layout()
        if layout is not None and walk == "compiled" and _forest_kernel is not None:
            sums = np.empty(n, np.float64)
            _forest_kernel.leaf_sums(xt, layout.feature, layout.threshold, layout.value,
                                     layout.base.ravel(), self.depth, sums)
        else:
            if walk not in ("compiled", "numpy"):
                raise ValueError(f"walk must be 'compiled' or 'numpy', got {walk!r}")
            leaves = (self.value[self._walk_pointers(xt)] if layout is None
                      else layout.value[self._walk_complete(xt, layout)])
            # summed tree by tree in order, as the compiled walk adds them
            sums = leaves.sum(axis=0)
        if self.kind == "mean_probability":
            p = sums / len(self.roots)
        else:
            p = 1.0 / (1.0 + np.exp(-(sums + self.baseline)))
        return p.astype(np.float32)

    def _walk_complete(self, xt: np.ndarray, layout: _CompleteLayout) -> np.ndarray:
        """(T, N) slot of each sample's leaf in every tree. np.take into preallocated buffers is
        ~40% faster than fancy indexing, which allocates."""
        n = xt.shape[1]
        # the roots' level: every sample of a tree reads the same feature, one row of xt
        roots = layout.base[:, 0] + 1
        go_right = np.greater(xt.take(layout.feature[roots], axis=0),
                              layout.threshold[roots][:, None])
        slot = (layout.base + 2) + go_right  # 2 * root - base, plus the comparison
        offsets = layout.feature * np.int32(n)  # each slot's row start in the flat xt
        flat, cols = xt.ravel(), np.arange(n, dtype=np.int32)[None, :]
        at = np.empty(slot.shape, np.int32)
        for _ in range(self.depth - 1):
            np.take(offsets, slot, out=at)
            at += cols
            np.greater(np.take(flat, at), np.take(layout.threshold, slot), out=go_right)
            slot <<= 1
            slot -= layout.base
            slot += go_right
        return slot

    def _walk_pointers(self, xt: np.ndarray) -> np.ndarray:
        """(T, N) leaf node of each sample in every tree, by the file's child pointers: for
        ensembles too deep for the complete layout (about 25% slower per level)."""
        n = xt.shape[1]
        offsets = self.feature.astype(np.int32) * np.int32(n)
        flat, cols = xt.ravel(), np.arange(n, dtype=np.int32)[None, :]
        node = np.repeat(self.roots[:, None], n, axis=1)
        at = np.empty(node.shape, np.int32)
        go_right = np.empty(node.shape, bool)
        for _ in range(self.depth):
            np.take(offsets, node, out=at)
            at += cols
            np.greater(np.take(flat, at), np.take(self.threshold, node), out=go_right)
            np.take(self.left, node, out=node)
            node += go_right
        return node

    def complete_layout(self) -> _CompleteLayout | None:
        """The complete-tree copy that :meth:`predict_proba` walks, built level by level once;
        None when it would take more than MAX_LAYOUT_SLOTS (trees of unlimited depth).

        ModelError when a tree is deeper than the stated depth: only from a damaged file,
        which the loader then refuses."""
        trees, depth = len(self.roots), self.depth
        slots = 2 ** (depth + 1)
        if self._complete is not None or trees * slots > MAX_LAYOUT_SLOTS:
            return self._complete
        feature = np.zeros(trees * slots, np.int32)
        threshold = np.full(trees * slots, np.inf, np.float32)
        value = np.zeros(trees * slots, np.float64)
        base = np.arange(trees, dtype=np.int32) * np.int32(slots)
        # one entry per reachable slot of the level: its tree, its slot, the node it holds
        tree, slot, node = np.arange(trees), base + 1, self.roots.astype(np.intp)
        for level in range(depth + 1):
            leaf = self.left[node] == node
            if level == depth and not leaf.all():
                raise ModelError(f"a tree is deeper than the model's stated depth {depth}")
            inner = ~leaf
            value[slot[leaf]] = self.value[node[leaf]]
            feature[slot[inner]] = self.feature[node[inner]]
            threshold[slot[inner]] = self.threshold[node[inner]]
            if level == depth:
                break
            # an inner node's children go to both child slots; a leaf goes on to its left one
            left_slot = 2 * slot - base[tree]
            tree = np.concatenate([tree, tree[inner]])
            slot = np.concatenate([left_slot, left_slot[inner] + 1])
            node = np.concatenate([np.where(leaf, node, self.left[node]),
                                   self.left[node[inner]] + 1]).astype(np.intp)
        self._complete = _CompleteLayout(feature, threshold, value, base[:, None])
        return self._complete

    @property
    def n_trees(self) -> int:
        return len(self.roots)

    @property
    def n_nodes(self) -> int:
        return len(self.feature)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays the file stores (the rest of the ensemble is metadata)."""
        return {"feature": self.feature, "threshold": self.threshold, "left": self.left,
                "value": self.value, "roots": self.roots}


def floor_float32(values: np.ndarray) -> np.ndarray:
    """Largest float32 <= each float64 value: keeps ``x <= t`` exact for float32 inputs."""
    values = np.asarray(values, np.float64)
    out = values.astype(np.float32)
    above = out.astype(np.float64) > values
    out[above] = np.nextafter(out[above], np.float32(-np.inf))
    return out


def from_trees(kind: str, trees: list[dict[str, np.ndarray]], n_features: int,
               baseline: float = 0.0) -> TreeEnsemble:
    """Build the flat layout from per-tree arrays.

    Each tree is a dict with ``feature``, ``threshold`` (float64), ``left``, ``right`` (-1 at
    leaves) and ``value`` (the leaf output), indexed by the tree's own node ids.
    """
    if kind not in KINDS:
        raise ModelError(f"unknown ensemble kind {kind!r}")
    feats, thrs, lefts, vals, roots = [], [], [], [], []
    offset, depth = 0, 0
    for tree in trees:
        order: list[int] = []  # new position -> old node id, children placed side by side
        position = {0: 0}
        order.append(0)
        queue, depths = [0], {0: 0}
        while queue:
            node = queue.pop(0)
            if tree["left"][node] >= 0:
                for child in (int(tree["left"][node]), int(tree["right"][node])):
                    position[child] = len(order)
                    order.append(child)
                    depths[child] = depths[node] + 1
                    queue.append(child)
        depth = max(depth, max(depths.values()))
        old = np.array(order)
        is_leaf = tree["left"][old] < 0
        new_left = np.where(is_leaf, np.arange(len(old)),
                            [position.get(int(c), 0) for c in tree["left"][old]])
        feats.append(np.where(is_leaf, 0, tree["feature"][old]).astype(np.int32))
        thr = floor_float32(tree["threshold"][old])
        thr[is_leaf] = np.inf
        thrs.append(thr)
        lefts.append((new_left + offset).astype(np.int32))
        vals.append(np.where(is_leaf, tree["value"][old], 0.0).astype(np.float64))
        roots.append(offset)
        offset += len(old)
    return TreeEnsemble(kind, np.concatenate(feats), np.concatenate(thrs), np.concatenate(lefts),
                        np.concatenate(vals), np.array(roots, np.int32), depth, float(baseline),
                        int(n_features))


@dataclass
class ModelFile:
    """A model as the node uses it: the ensemble plus everything needed to reproduce its inputs."""

    ensemble: TreeEnsemble
    metadata: dict[str, Any] = field(default_factory=dict)
    sha256: str = ""
    #: the grid-cell forest of the dense sky mask, when the file has one
    mask: TreeEnsemble | None = None
    #: the self-check rows stored in the file (kept so :func:`with_mask` can rewrite it)
    checks: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def mask_metadata(self) -> dict[str, Any]:
        return dict(self.metadata.get("mask", {}))

    @property
    def feature_names(self) -> list[str]:
        return list(self.metadata["feature_names"])

    @property
    def operating_threshold(self) -> float:
        """The sky threshold training chose for this model (0.5 when it recorded none)."""
        return float(self.metadata.get("operating_threshold", 0.5))

    @property
    def mask_operating_threshold(self) -> float:
        """The ``mask.threshold`` training chose for the mask forest: its no-harm point (0.5
        when it recorded none)."""
        return float(self.mask_metadata.get("operating_threshold", 0.5))

    @property
    def input_kind(self) -> str:
        """``colour``, or ``mono`` for a model trained on greyscale frames."""
        return str(self.metadata.get("training_data", {}).get("input", "colour"))

    @property
    def label_convention(self) -> str:
        """How its training masks were read: ``as-labelled``, or ``tree`` (the sky between
        branches counted as tree; :func:`sky_filter_training.evaluation.labels.tree_convention`)."""
        return str(self.metadata.get("training_data", {}).get("label_convention", "as-labelled"))

    @property
    def model_id(self) -> str:
        return f"{self.metadata.get('name', 'model')}@{self.sha256[:12]}"


def _encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def _decode_array(name: str, spec: Any) -> np.ndarray:
    try:
        a = np.frombuffer(spec["data"], dtype=np.dtype(spec["dtype"]))
        return a.reshape(spec["shape"]).copy()
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"array {name!r} in the model file is malformed: {exc}") from exc


def _digest(metadata_json: str, arrays: dict[str, dict[str, Any]]) -> str:
    h = hashlib.sha256(metadata_json.encode())
    for name in sorted(arrays):
        spec = arrays[name]
        h.update(f"{name}|{spec['dtype']}|{spec['shape']}|".encode())
        h.update(spec["data"])
    return h.hexdigest()


SELF_CHECK_TOLERANCE = 1e-6


def _ensemble_metadata(e: TreeEnsemble) -> dict[str, Any]:
    return {"kind": e.kind, "depth": e.depth, "baseline": e.baseline,
            "n_model_features": e.n_features, "n_trees": e.n_trees, "n_nodes": e.n_nodes}


def save(path: str | os.PathLike[str], ensemble: TreeEnsemble, metadata: dict[str, Any],
         check_x: np.ndarray | None = None, check_p: np.ndarray | None = None,
         mask: TreeEnsemble | None = None, mask_metadata: dict[str, Any] | None = None,
         mask_check: tuple[np.ndarray, np.ndarray] | None = None) -> str:
    """Write the model file atomically; return its content SHA-256.

    ``check_x`` / ``check_p``: feature rows and the probabilities the training library gave
    for them; :func:`load` recomputes them with the numpy traversal and refuses a file where
    they differ, so every load proves the arrays still mean what the estimator meant.
    ``mask``: the optional second forest that classifies grid cells for the dense sky mask
    (:mod:`sky_filter_ros.filter.dense_mask`), with its own metadata and self-check rows.
    """
    meta = dict(metadata)
    meta.pop("mask", None)
    meta.update(_ensemble_metadata(ensemble))
    arrays = {k: _encode_array(v) for k, v in ensemble.arrays().items()}
    if check_x is not None and check_p is not None:
        arrays["check_x"] = _encode_array(np.asarray(check_x, np.float32))
        arrays["check_p"] = _encode_array(np.asarray(check_p, np.float64))
    if mask is not None:
        meta["mask"] = {**(mask_metadata or {}), **_ensemble_metadata(mask)}
        arrays.update({MASK_PREFIX + k: _encode_array(v) for k, v in mask.arrays().items()})
        if mask_check is not None:
            arrays[MASK_PREFIX + "check_x"] = _encode_array(np.asarray(mask_check[0], np.float32))
            arrays[MASK_PREFIX + "check_p"] = _encode_array(np.asarray(mask_check[1], np.float64))
    meta_json = json.dumps(meta, sort_keys=True)
    digest = _digest(meta_json, arrays)
    payload = {"format": FILE_FORMAT, "format_version": FILE_FORMAT_VERSION,
               "metadata": meta_json, "arrays": arrays, "sha256": digest}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        joblib.dump(payload, tmp, protocol=4)
        # mkstemp makes the file 0600; a model is read by whoever runs the node
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return digest


def with_mask(source: str | os.PathLike[str], out: str | os.PathLike[str], mask: TreeEnsemble,
              mask_metadata: dict[str, Any], mask_check: tuple[np.ndarray, np.ndarray]) -> str:
    """Write ``source``'s keypoint model, unchanged, with this mask forest beside it (replacing
    any it had): the keypoint model and the mask stay one file that loads one safe way."""
    m = load(source)
    checks = m.checks
    return save(out, m.ensemble, m.metadata, checks.get("check_x"), checks.get("check_p"),
                mask, mask_metadata, mask_check)


class _PlainDataUnpickler(pickle.Unpickler):
    """Unpickles plain containers and scalars only; any class or function reference is refused."""

    def find_class(self, module: str, name: str) -> Any:
        raise ModelError(f"model file refers to {module}.{name}; a model file holds plain data "
                         "only, so it is refused (it could run code)")


def load(path: str | os.PathLike[str]) -> ModelFile:
    """Read and verify a model file; ModelError with the reason for any file that cannot be used."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"cannot read model file {path}: {exc.strerror or exc}") from exc
    try:
        payload = _PlainDataUnpickler(io.BytesIO(raw)).load()
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from exc
    except Exception as exc:  # any unpickling failure means a broken file
        raise ModelError(f"{path} is not a readable model file (truncated or corrupted?): "
                         f"{type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        raise ModelError(f"{path} is not a sky_filter_ros model file")
    if payload.get("format_version") != FILE_FORMAT_VERSION:
        raise ModelError(f"{path} has model file format {payload.get('format_version')}, "
                         f"this version reads {FILE_FORMAT_VERSION}")
    meta_json, arrays = payload.get("metadata"), payload.get("arrays")
    if not isinstance(meta_json, str) or not isinstance(arrays, dict):
        raise ModelError(f"{path} is missing its metadata or arrays")
    try:
        digest = _digest(meta_json, arrays)
    except (KeyError, TypeError) as exc:
        raise ModelError(f"{path} has malformed arrays: {exc}") from exc
    if digest != payload.get("sha256"):
        raise ModelError(f"{path} fails its SHA-256 check: the file was changed after it was "
                         "written")
    meta = json.loads(meta_json)
    a = {name: _decode_array(name, spec) for name, spec in arrays.items()}
    ensemble = _ensemble(path, meta, a, "")
    mask = _ensemble(path, meta["mask"], a, MASK_PREFIX) if "mask" in meta else None
    checks = {k: v for k, v in a.items() if k.endswith("check_x") or k.endswith("check_p")}
    return ModelFile(ensemble, meta, digest, mask, checks)


def _ensemble(path: Path, meta: dict[str, Any], a: dict[str, np.ndarray],
              prefix: str) -> TreeEnsemble:
    """One verified ensemble of the file: structure checked, self-check rows recomputed."""
    what = "mask forest" if prefix else "model"
    try:
        ensemble = TreeEnsemble(meta["kind"], a[prefix + "feature"].astype(np.int32),
                                a[prefix + "threshold"].astype(np.float32),
                                a[prefix + "left"].astype(np.int32),
                                a[prefix + "value"].astype(np.float64),
                                a[prefix + "roots"].astype(np.int32),
                                int(meta["depth"]), float(meta["baseline"]),
                                int(meta["n_model_features"]))
    except (KeyError, TypeError) as exc:
        raise ModelError(f"{path}: {what} lacks {exc}") from exc
    _check_structure(path, ensemble)
    try:
        ensemble.complete_layout()  # now, not on the first frame
    except ModelError as exc:
        raise ModelError(f"{path}: {what}: {exc}") from exc
    if prefix + "check_x" in a and prefix + "check_p" in a:
        got = ensemble.predict_proba(a[prefix + "check_x"]).astype(np.float64)
        worst = float(np.max(np.abs(got - a[prefix + "check_p"]), initial=0.0))
        if not worst <= SELF_CHECK_TOLERANCE:
            raise ModelError(f"{path}: {what} self-check failed, probabilities differ from the "
                             f"training library's by {worst:.2e}")
    return ensemble


def _check_structure(path: Path, e: TreeEnsemble) -> None:
    """Refuse arrays that would index out of bounds (a file can be consistent yet wrong)."""
    m = e.n_nodes
    if e.kind not in KINDS:
        raise ModelError(f"{path}: unknown ensemble kind {e.kind!r}")
    sizes = {len(e.threshold), len(e.left), len(e.value)}
    if sizes != {m} or m == 0 or len(e.roots) == 0:
        raise ModelError(f"{path}: node arrays have inconsistent sizes")
    internal = np.isfinite(e.threshold)
    if (e.left.min() < 0 or e.left.max() >= m or np.any(e.left[internal] + 1 >= m)
            or e.roots.min() < 0 or e.roots.max() >= m):
        raise ModelError(f"{path}: node indices out of range")
    if e.feature.min() < 0 or e.feature.max() >= max(e.n_features, 1):
        raise ModelError(f"{path}: feature indices out of range")
    if not 0 < e.depth <= 64:
        raise ModelError(f"{path}: tree depth {e.depth} out of range")
