"""Do no harm: what each source left out of training keeps and loses over the threshold, and
what frame-level rules on top of the keypoint decisions would buy.

Reads the left-out probabilities that ``sky-filter-train run --loso`` saves
(``OUT/loso_probabilities.npz``): every source scored by a model fitted without it, with the
threshold chosen without it. No fitting here.

Frame-level rules tried (each only turns sky calls back into kept keypoints):
- ``strong K@T``: a frame keeps all its keypoints unless at least K of them have P(sky) >= T
  (a frame with real sky has some keypoints the model is sure of);
- ``call share S``: a frame keeps all unless at least a share S of its keypoints are called
  sky (an indoor frame's false calls are few and scattered).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sky_filter_training import loso
from sky_filter_training.evaluation import scoring
from sky_filter_training.samples import Samples

THRESHOLDS = (0.5, 0.6, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95)
RULES = (("strong", 5, 0.9), ("strong", 10, 0.9), ("strong", 5, 0.95), ("share", 0.02, 0.0),
         ("share", 0.05, 0.0))
KEEP = 0.95
#: what the threshold rule may ask of the training sources' out-of-fold calls (the nested study)
RULE_KEPT = (0.95, 0.96, 0.97, 0.98, 0.99)


def kept_removed(label: np.ndarray, called: np.ndarray) -> tuple[float, float]:
    """(non-sky kept, sky removed) of the keypoints ``called`` sky."""
    return float(1 - called[~label].mean()), float(called[label].mean())


def oracle_threshold(label: np.ndarray, p: np.ndarray) -> float:
    """The threshold above which a source keeps exactly KEEP of its non-sky keypoints
    (``p > it`` is called sky): each source's own, an oracle no user has."""
    non_sky = np.sort(p[~label])
    return float(non_sky[int(np.ceil(KEEP * len(non_sky))) - 1]) if len(non_sky) else 1.0


def trade_off(store: Samples, held: list[loso.HeldOut], shipped: float) -> dict[str, Any]:
    """Per left-out source: non-sky kept / sky removed at each threshold, at its own left-out
    threshold (chosen without it: what a sixth camera gets), at ``shipped`` (the shipped
    model's default, chosen from every source's out-of-fold calls, this one's among them), and
    at the threshold that would keep exactly 95% (an oracle no user has)."""
    out: dict[str, Any] = {}
    for h in held:
        label, p = store.label[h.rows], h.probability
        oracle = oracle_threshold(label, p)
        out[h.source] = {
            "threshold": h.threshold,
            "at_threshold": kept_removed(label, p >= h.threshold),
            "shipped_threshold": shipped,
            "at_shipped": kept_removed(label, p >= shipped),
            "oracle_threshold": oracle,
            "at_oracle": kept_removed(label, p > oracle),
            "curve": {f"{t:.2f}": kept_removed(label, p >= t) for t in THRESHOLDS},
        }
    return out


def nested_rule(store: Samples, held: list[loso.HeldOut]) -> dict[str, Any]:
    """Per share K the rule asks of the training sources' out-of-fold calls: each left-out
    source's threshold chosen on its fold's out-of-fold calls of the other sources (as the
    shipped threshold is chosen on all five), and what the source left out then keeps and
    loses. Which K keeps KEEP on a camera the rule never saw: the margin the rule needs."""
    out: dict[str, Any] = {}
    for k in RULE_KEPT:
        per = {}
        for h in held:
            rows = h.oof_rows
            t = scoring.no_harm_threshold(store.label[rows], h.oof_probability,
                                          store.source[rows], kept=k)
            label = store.label[h.rows]
            per[h.source] = (t, *kept_removed(label, h.probability >= t))
        out[f"{k:.2f}"] = per
    return out


def frame_rules(store: Samples, held: list[loso.HeldOut]) -> dict[str, Any]:
    """Per rule and threshold, per source: non-sky kept / sky removed with the rule applied."""
    p = np.zeros(len(store), np.float32)
    for h in held:
        p[h.rows] = h.probability
    image, n_images = store.image, len(store.image_ids)
    keypoints = np.bincount(image, minlength=n_images)
    out: dict[str, Any] = {}
    for t in (0.6, 0.7, 0.8):
        called = p >= t
        variants = {"none": called}
        for kind, k, t_hi in RULES:
            if kind == "strong":
                strong = np.bincount(image, weights=p >= t_hi, minlength=n_images)
                variants[f"strong {k}@{t_hi}"] = called & (strong >= k)[image]
            else:
                share = np.bincount(image, weights=called, minlength=n_images) / \
                    np.maximum(keypoints, 1)
                variants[f"call share {k}"] = called & (share >= k)[image]
        for name, c in variants.items():
            out.setdefault(f"{t:.2f}", {})[name] = {
                s: kept_removed(store.label[store.source == s], c[store.source == s])
                for s in sorted(set(store.sources))}
    return out


def nested_markdown(nested: dict[str, Any]) -> str:
    sources = list(next(iter(nested.values())))
    lines = ["## The rule's margin: what the training sources must keep out of fold", "",
             "Each source left out of the whole fit; its threshold chosen on the other "
             "sources' out-of-fold calls, asking each to keep K of its non-sky keypoints. "
             "Threshold: non-sky kept / sky removed on the source left out.", "",
             "| K | " + " | ".join(sources) + " | lowest kept | mean removed |",
             "|---|" + "---|" * (len(sources) + 2)]
    for k, per in nested.items():
        lines.append(_summary_row([k], [f"{per[s][0]:.2f}: {per[s][1]:.3f} / {per[s][2]:.3f}"
                                        for s in sources],
                                  [per[s][1:] for s in sources]))
    return "\n".join(lines) + "\n"


def _summary_row(first: list[str], cells: list[str],
                 kept_removed: list[tuple[float, float]]) -> str:
    """A table row of per-source cells closed by the lowest non-sky kept and the mean sky
    removed over the sources."""
    kept, removed = zip(*kept_removed, strict=True)
    return (f"| {' | '.join(first)} | " + " | ".join(cells)
            + f" | {min(kept):.3f} | {np.mean(removed):.3f} |")


def markdown(trade: dict[str, Any], rules: dict[str, Any]) -> str:
    sources = list(trade)
    lines = ["## Each source left out: non-sky kept / sky removed over the threshold", "",
             "| source | " + " | ".join(f"{t:.2f}" for t in THRESHOLDS)
             + " | its left-out threshold | the shipped threshold "
             "| the 95%-keeping threshold (oracle) |",
             "|---|" + "---|" * (len(THRESHOLDS) + 3)]
    for s in sources:
        r = trade[s]
        lines.append(f"| {s} | " + " | ".join(f"{a:.3f} / {b:.3f}" for a, b in
                                                r["curve"].values())
                     + f" | {r['threshold']:.2f}: {r['at_threshold'][0]:.3f} / "
                     f"{r['at_threshold'][1]:.3f} | {r['shipped_threshold']:.2f}: "
                     f"{r['at_shipped'][0]:.3f} / {r['at_shipped'][1]:.3f} | "
                     f"{r['oracle_threshold']:.2f}: "
                     f"{r['at_oracle'][0]:.3f} / {r['at_oracle'][1]:.3f} |")
    oracle_mean = np.mean([trade[s]["at_oracle"][1] for s in sources])
    shipped_mean = np.mean([trade[s]["at_shipped"][1] for s in sources])
    lines += ["", f"Mean sky removed at each source's own 95%-keeping threshold (an oracle): "
              f"{oracle_mean:.3f}; at the shipped threshold: {shipped_mean:.3f}.", "",
              "## Frame-level rules on top (non-sky kept / sky removed, per source)", "",
              "| threshold | rule | " + " | ".join(sources) + " | lowest kept | mean removed |",
              "|---|---|" + "---|" * (len(sources) + 2)]
    for t, block in rules.items():
        for name, per in block.items():
            lines.append(_summary_row([t, name], [f"{per[s][0]:.3f} / {per[s][1]:.3f}"
                                                  for s in sources],
                                      [tuple(per[s]) for s in sources]))
    return "\n".join(lines) + "\n"
