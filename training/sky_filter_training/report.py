"""The training report: Markdown with PNG figures, every figure saying its data and split."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.filter import overlay, sharpness, structure
from sky_filter_training import loso
from sky_filter_training.evaluation import scoring as metrics


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.3f}"


def _table(block: dict) -> list[str]:
    keys = ["accuracy", "balanced_accuracy", "sky_precision", "sky_recall", "sky_f1", "roc_auc"]
    lines = ["| source | keypoints | sky share | " + " | ".join(keys) +
             " | confusion (tn fp fn tp) |",
             "|---" * (len(keys) + 4) + "|"]
    for name, s in block.items():
        if not isinstance(s, dict):
            continue
        c = s["confusion"]
        lines.append(f"| {name} | {s['keypoints']} | {_fmt(s['sky_share'])} | " +
                     " | ".join(_fmt(s[k]) for k in keys) +
                     f" | {c['tn']} {c['fp']} {c['fn']} {c['tp']} |")
    return lines


def curves_figure(path: Path, label, probability, source, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.metrics import precision_recall_curve, roc_curve

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2))
    for s in ["pooled", *map(str, np.unique(source))]:
        j = np.ones(len(label), bool) if s == "pooled" else source == s
        if not 0 < label[j].sum() < j.sum():
            continue
        fpr, tpr, _ = roc_curve(label[j], probability[j])
        prec, rec, _ = precision_recall_curve(label[j], probability[j])
        a.plot(fpr, tpr, label=s)
        b.plot(rec, prec, label=s)
    a.plot([0, 1], [0, 1], "k:", lw=0.8)
    a.set(xlabel="false positive rate (non-sky called sky)", ylabel="sky recall", title="ROC")
    b.set(xlabel="sky recall", ylabel="sky precision", title="precision-recall")
    a.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def importance_figure(path: Path, estimator, names: list[str],
                      title: str) -> list[tuple[str, float]]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    imp = getattr(estimator, "feature_importances_", None)
    if imp is None:
        return []
    order = np.argsort(imp)[::-1][:20]
    ranked = [(names[i], float(imp[i])) for i in order]
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.barh([n for n, _ in ranked][::-1], [v for _, v in ranked][::-1])
    ax.set(xlabel="impurity importance", title=title)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return ranked


def overlay_figures(out_dir: Path, store_dir: Path, samples, probability_by_row, rows,
                    threshold: float, n_images: int = 4, seed: int = 0) -> list[str]:
    """A few validation images: the model's overlay beside the sky mask, one per source first."""
    rng = np.random.default_rng(seed)
    images = np.unique(samples.image[rows])
    by_source: dict[str, list[int]] = {}
    for i in images:
        by_source.setdefault(samples.sources[i], []).append(int(i))
    chosen = [int(rng.choice(v)) for v in by_source.values()][:n_images]
    names = []
    for i in chosen:
        image = cv2.imread(samples.image_paths[i])
        r = rows[samples.image[rows] == i]
        p = probability_by_row[np.searchsorted(rows, r)]
        with np.load(Path(store_dir) / "samples" /
                     (samples.image_ids[i].replace("/", "__") + ".npz")) as d:
            points = d["points"]
        drawn = overlay.draw(image, points, p >= threshold, legend=f"{samples.image_ids[i]}")
        mask_panel = _mask_panel(image, samples.image_paths[i])
        name = f"overlay_{i:04d}.jpg"
        pair = np.hstack([drawn, mask_panel])
        scale = min(1.0, 960 / pair.shape[1])  # keeps the report small
        pair = cv2.resize(pair, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(out_dir / name), pair, [cv2.IMWRITE_JPEG_QUALITY, 88])  # photos: JPEG
        names.append(name)
    return names


#: the sky of the mask panels, as OpenCV draws (B, G, R): orange, as the captions say, and
#: apart from the keypoint colours beside it (the overlay's sky blue, the gallery's cyan)
MASK_PANEL_SKY = (60, 160, 255)


def _mask_panel(image: np.ndarray, image_path: str) -> np.ndarray:
    """The image darkened, its sky mask's sky in orange: the labels the figure is scored by."""
    p = Path(image_path)
    for suffix in (".png", ".jpg"):
        m = p.parent.parent / "sky_masks" / (p.stem + suffix)
        if m.exists():
            mask = cv2.imread(str(m), cv2.IMREAD_GRAYSCALE)
            if mask is not None and mask.shape == image.shape[:2]:
                panel = image.copy() // 3
                panel[mask > 127] = MASK_PANEL_SKY
                return panel
    return np.zeros_like(image)


def _targets_row(name: str, block: dict) -> str:
    """One source's line of the targets tables: what a vSLAM front end gets."""
    def cell(subset: str) -> str:
        b = block[subset]
        return (f"{_fmt(b['balanced_accuracy'])} | {_fmt(b['roc_auc'])} | "
                f"{_fmt(b['sky_removed'])} | {_fmt(b['non_sky_kept'])}")
    outside = cell("outside_boundary_band")
    return f"| {name} | {block['threshold']:.2f} | {cell('all')} | {outside} |"


def _unseen_camera_lines(summary: dict) -> list[str]:
    unseen = summary.get("unseen_camera") or {}
    if not unseen:
        return []
    lines = ["## A camera it has never seen: leave-one-source-out",
             "For each source, the whole fit (balancing, search, operating threshold) "
             "ran on the other sources only; the model then scored every keypoint of the left-out "
             "source. Targets: balanced accuracy >= 0.85 on average and >= 0.75 on each source, "
             "ROC AUC >= 0.90, non-sky kept >= 0.90 with sky removed >= 0.80.", "",
             f"**Mean of per-source balanced accuracy, left-out sources, all keypoints, at each "
             f"fold's operating threshold: {unseen['loso_mean']:.3f}** (lowest source "
             f"{unseen['loso_min']:.3f}).", "",
             "| left-out source | threshold | balanced accuracy | ROC AUC | sky removed | "
             "non-sky kept | outside 5 px band: balanced accuracy | ROC AUC | sky removed | "
             "non-sky kept |", "|---|---|---|---|---|---|---|---|---|---|"]
    lines += [_targets_row(k, v) for k, v in sorted(unseen["loso"].items())]
    lines += _spread_lines(unseen)
    seeded = any("loso_mean_over_seeds" in r for r in unseen["comparison"])
    lines += ["", "### Feature sets: seen cameras (grouped) and unseen ones (LOSO)",
              "Mean (lowest) per-source balanced accuracy; grouped at threshold 0.5, LOSO at each "
              "fold's operating threshold"
              + (", first with the first seed, then over every seed of the spread above." if seeded
                 else "."), "",
              "| features | n | model | grouped | leave-one-source-out |"
              + (" over the seeds: mean of the means | range | lowest source |"
                 if seeded else ""),
              "|---|---|---|---|---|" + ("---|---|---|" if seeded else "")]
    for r in unseen["comparison"]:
        row = (f"| {r['features']} | {r['n_features']} | {r['model']} | "
               f"{r['grouped_mean']:.3f} ({r['grouped_min']:.3f}) | "
               f"{r['loso_mean']:.3f} ({r['loso_min']:.3f}) |")
        if seeded and "loso_mean_over_seeds" in r:
            row += (f" {np.mean(r['loso_mean_over_seeds']):.3f} | "
                    f"{_range(r['loso_mean_over_seeds'])} | {_range(r['loso_min_over_seeds'])} |")
        elif seeded:
            row += " | | |"
        lines.append(row)
    return [*lines, ""]


def _range(values: list[float], digits: int = 3) -> str:
    low, high = f"{min(values):.{digits}f}", f"{max(values):.{digits}f}"
    return low if low == high else f"{low}-{high}"


def _spread_lines(unseen: dict) -> list[str]:
    """How far the left-out figures move with the seed, and how few frames decide them."""
    lines: list[str] = []
    spread = unseen.get("seed_spread")
    if spread:
        seeds = spread["seeds"]
        lines += ["", f"### How far these figures move with the random seed ({len(seeds)} seeds: "
                  f"{', '.join(map(str, seeds))})",
                  "The same left-out fits with other seeds for the undersampling, the search "
                  "and the forest; lowest-highest over the seeds. A difference between two "
                  "models smaller than this range is not progress.", "",
                  f"Mean of per-source balanced accuracy: {_range(spread['loso_mean'])} "
                  f"(lowest source {_range(spread['loso_min'])}).", "",
                  "| left-out source | threshold | balanced accuracy | ROC AUC | sky removed | "
                  "non-sky kept |", "|---|---|---|---|---|---|"]
        for source, r in sorted(spread["per_source"].items()):
            lines.append(f"| {source} | {_range(r['threshold'], 2)} | "
                         f"{_range(r['balanced_accuracy'])} | {_range(r['roc_auc'])} | "
                         f"{_range(r['sky_removed'])} | {_range(r['non_sky_kept'])} |")
    worst = unseen.get("worst_frames_share")
    if worst:
        lines += ["", "### How few frames decide a source's figure",
                  "The share of a left-out source's errors that its two worst frames hold "
                  "(first run): where it is large, the pooled figure is about those frames.",
                  "", "| left-out source | frames | wrongly removed non-sky in its 2 worst "
                  "frames | wrongly kept sky in its 2 worst frames |", "|---|---|---|---|"]
        for source, r in sorted(worst.items()):
            lines.append(f"| {source} | {int(r['frames'])} | {_fmt(r['non_sky_removed'])} | "
                         f"{_fmt(r['sky_kept'])} |")
    return lines


def write(out_dir: Path, summary: dict, figures: dict[str, str]) -> Path:
    """report.md and report.json in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
    v = summary["validation"]["group"]
    lines = [
        f"# Training report: {summary['name']}",
        "",
        f"Data: {summary['data']} ({summary['images']} images, {summary['keypoints']} labelled "
        f"keypoints after dropping void; sources: {', '.join(summary['sources'])}).",
        f"Model: {summary['estimator']} {summary['best_params']}, {summary['n_trees']} trees, "
        f"depth {summary['depth']}, {summary['n_nodes']} nodes, "
        f"file {summary['model_bytes']} bytes.",
        f"Features ({len(summary['feature_names'])}): {', '.join(summary['feature_names'])}.",
        f"ORB: {summary['orb']}.",
        f"Operating threshold (the node's default sky_threshold; chosen on the search folds' "
        f"out-of-fold predictions for all keypoints of the training part): "
        f"{summary['operating_threshold']:.2f}.",
        f"Predict time per 2000 keypoints (numpy traversal, one thread): "
        f"{summary['predict_ms_per_2000']:.2f} ms (budget {summary['predict_budget_ms']} ms).",
        "",
        *_unseen_camera_lines(summary),
        "## Grouped validation (no group in both train and validation)",
        f"Validation groups: {', '.join(summary['validation_groups'])}. Training was "
        f"{_balancing_words(summary.get('balancing'))} "
        f"({summary.get('balanced_training_rows', '?')} rows); validation keypoints are all of "
        "those images, unbalanced.",
        "",
        f"**Mean of per-source balanced accuracy, all keypoints, centre-pixel label, threshold "
        f"0.5: {v['threshold_0.5']['all']['mean_per_source_balanced_accuracy']:.3f}** "
        f"(lowest source {v['threshold_0.5']['all']['min_per_source_balanced_accuracy']:.3f}).",
        "",
    ]
    for key, title in (("threshold_0.5", "threshold 0.5"),
                       ("operating", f"operating threshold {summary['operating_threshold']:.2f}")):
        for subset in ("all", "outside_boundary_band"):
            what = "all keypoints" if subset == "all" else \
                f"keypoints more than {metrics.BOUNDARY_BAND_PX:.0f} px from a mask boundary"
            block = v[key][subset]
            lines += [f"### {title}, {what}, centre-pixel label",
                      f"Mean per-source balanced accuracy "
                      f"{block['mean_per_source_balanced_accuracy']:.3f}.", "", *_table(block), ""]
    lines += ["### Patch-share label (sky if at least half of the 31x31 patch is sky), "
              "threshold 0.5, all keypoints", "", *_table(v["patch_label"]["all"]), "",
              f"The centre-pixel and patch-share labels disagree on "
              f"{summary['label_disagreement']:.1%} of validation keypoints; "
              f"{summary['sky_near_boundary']:.1%} of sky-centre validation keypoints lie within "
              f"{metrics.BOUNDARY_BAND_PX:.0f} px of a mask boundary.", "",
              "### Balanced validation set (as in the source method: equal sky and non-sky, "
              "per source, threshold 0.5)", "", *_table(v["balanced"]), "",
              "### Sky precision / recall over thresholds (grouped validation, all keypoints)", "",
              "| source | threshold | sky precision | sky recall | balanced accuracy |",
              "|---|---|---|---|---|"]
    for s, rows in v["thresholds"].items():
        for t, r in rows.items():
            lines.append(f"| {s} | {t} | {_fmt(r['sky_precision'])} | {_fmt(r['sky_recall'])} | "
                         f"{_fmt(r['balanced_accuracy'])} |")
    rnd = summary["validation"].get("random")
    if rnd:
        g = v["threshold_0.5"]["all"]
        lines += ["", "## Grouped split vs the source method's random 80/20 keypoint split",
                  "Same settings, threshold 0.5, all keypoints. The random split puts neighbouring "
                  "frames of the same scene on both sides and so overstates accuracy.", "",
                  "| source | grouped balanced accuracy | random balanced accuracy |",
                  "|---|---|---|"]
        for s in [k for k in g if isinstance(g[k], dict)]:
            lines.append(f"| {s} | {_fmt(g[s]['balanced_accuracy'])} | "
                         f"{_fmt(rnd['all'][s]['balanced_accuracy'])} |")
        lines.append(f"| mean per source | {g['mean_per_source_balanced_accuracy']:.3f} | "
                     f"{rnd['all']['mean_per_source_balanced_accuracy']:.3f} |")
    held_out = ("one source held out per fold" if summary.get("search_folds") == "sources"
                else "groups held out")
    if summary.get("training_copies"):
        lines += ["", f"Trained also on blurred copies of its training images (--copies, "
                  f"{summary['training_copies']}): {summary['training_copy_rows']} of the "
                  f"{summary['balanced_training_rows']} balanced training rows; every figure "
                  "scores the sharp frames."]
    if summary.get("fixed_forest"):
        lines += ["", f"## No hyperparameter search: the forest was fixed (--forest "
                  f"{summary['fixed_forest']})"]
    else:
        lines += ["", f"## Hyperparameter search (RandomizedSearchCV on the training part, "
                  f"{held_out}; balanced accuracy; of the candidates within 0.005 of the best, "
                  "the cheapest is kept)", "", "| params | mean balanced accuracy |", "|---|---|"]
        for r in sorted(summary["search"], key=lambda r: -r["mean_balanced_accuracy"]):
            lines.append(f"| {r['params']} | {r['mean_balanced_accuracy']:.3f} |")
    lines += ["", "## Figures", ""]
    for name, caption in figures.items():
        lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    if summary.get("importances"):
        lines += ["## Most important features", "", "| feature | importance |", "|---|---|"]
        lines += [f"| {n} | {v:.3f} |" for n, v in summary["importances"]]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path



GALLERY_COLOURS = {"wrongly removed (non-sky called sky)": (255, 0, 255),
                   "wrongly kept (sky called non-sky)": (255, 255, 0),
                   "right": (0, 200, 0)}


def failure_gallery(out_dir: Path, store_dir: Path, samples, held_out,
                    per_source: int = 2, missed_per_source: int = 1) -> dict[str, str]:
    """Per held-out source, the frames with the most wrongly removed non-sky keypoints
    (``failure_*``) and with the most wrongly kept sky keypoints (``missed_*``): magenta
    wrongly removed, cyan wrongly kept, green right, beside the sky mask. The gallery of an
    earlier run in the same folder goes first: its frames are not this model's worst."""
    for pattern in ("failure_*.jpg", "missed_*.jpg"):
        for old in Path(out_dir).glob(pattern):
            old.unlink()
    figures = {}
    for h in held_out:
        images = samples.image[h.rows]
        label, called = samples.label[h.rows], h.probability >= h.threshold
        errors = loso.errors_per_frame(samples, h)
        for prefix, counts, count in (("failure", errors["non_sky_removed"], per_source),
                                      ("missed", errors["sky_kept"], missed_per_source)):
            for i in np.argsort(-counts, kind="stable")[:count]:
                if counts[i] == 0:
                    break
                mine = images == i
                name = f"{prefix}_{h.source}_{i:04d}.jpg"
                _gallery_frame(out_dir / name, store_dir, samples, i, label[mine], called[mine])
                what = ("non-sky keypoints wrongly removed" if prefix == "failure"
                        else "sky keypoints wrongly kept")
                of = int((~label[mine]).sum() if prefix == "failure" else label[mine].sum())
                figures[name] = (f"{h.source} left out of training, {samples.image_ids[i]}: "
                                 f"{int(counts[i])} of {of} {what} at threshold "
                                 f"{h.threshold:.2f}; wrongly removed magenta, wrongly kept "
                                 "cyan, right green; the sky mask beside it (orange = sky)")
    return figures


def _gallery_frame(path: Path, store_dir: Path, samples, i: int, label: np.ndarray,
                   called_sky: np.ndarray) -> None:
    image = cv2.imread(samples.image_paths[i])
    with np.load(Path(store_dir) / "samples" /
                 (samples.image_ids[i].replace("/", "__") + ".npz")) as d:
        points = d["points"]
    canvas = image.copy()
    radius = max(2, int(round(3 * max(image.shape[:2]) / 1000)))
    for (_, colour), keep in zip(GALLERY_COLOURS.items(),
                                 (~label & called_sky, label & ~called_sky, label == called_sky),
                                 strict=True):
        for x, y in points[keep]:
            cv2.circle(canvas, (int(round(x)), int(round(y))), radius, colour, -1)
    pair = np.hstack([canvas, _mask_panel(image, samples.image_paths[i])])
    scale = min(1.0, 960 / pair.shape[1])
    pair = cv2.resize(pair, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), pair, [cv2.IMWRITE_JPEG_QUALITY, 88])  # photos: JPEG


def tradeoff_figure(path: Path, label: np.ndarray, probability: np.ndarray,
                    source: np.ndarray, title: str) -> None:
    """Per source, non-sky kept against sky removed as the threshold moves (0.3 to 0.95)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thresholds = np.round(np.arange(0.3, 0.951, 0.05), 2)
    fig, ax = plt.subplots(figsize=(6, 5))
    for s in np.unique(source):
        j = source == s
        kept, removed = [], []
        for t in thresholds:
            sc = metrics.scores(label[j], probability[j], t)
            kept.append(sc.non_sky_kept)
            removed.append(sc.sky_recall)
        ax.plot(removed, kept, marker=".", label=str(s))
        for t, x, y in zip(thresholds, removed, kept, strict=True):
            if t in (0.5, 0.7, 0.9):
                ax.annotate(f"{t:.1f}", (x, y), fontsize=7)
    ax.axhline(metrics.NO_HARM_NON_SKY_KEPT, color="grey", lw=0.8, ls="--")
    ax.axvline(metrics.SKY_REMOVED_TARGET, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("sky keypoints removed")
    ax.set_ylabel("non-sky keypoints kept")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _feature_families(names: list[str]) -> str:
    """The feature families a model reads, in words, for its card."""
    families = [("colour and keypoint statistics", True),
                ("the density of the frame's keypoints around each keypoint",
                 any(n in structure.DENSITY for n in names)),
                ("its place among the frame's smooth bright regions and its colour relative to "
                 "the largest (the frame's own sky)", any(n in structure.REGIONS for n in names)),
                ("the texture around it (" + ", ".join(sorted(
                    {n.rsplit("_", 1)[1] + " px" for n in names if n in structure.TEXTURE},
                    key=lambda r: int(r.split()[0]))) + " boxes)",
                 any(n in structure.TEXTURE for n in names)),
                ("the sharpness of the edges at full resolution around it (cloud edges and "
                 "haze are soft)", any(n in sharpness.NAMES for n in names))]
    chosen = [text for text, used in families if used]
    return ", ".join(chosen[:-1]) + (" and " if len(chosen) > 1 else "") + chosen[-1]


def _balancing_words(balancing: dict | None) -> str:
    """How the training rows were undersampled, in words (``Balancing.as_dict``; a report
    from before it was recorded says only what every run did)."""
    if not balancing:
        return "balanced per source by undersampling"
    if not balancing.get("per_source", True):
        words = "balanced on the pooled set by undersampling"
    elif balancing.get("equal_sources"):
        small = int(balancing.get("small_source_rows") or 0)
        words = ("balanced per source by undersampling, every source giving as many rows per "
                 "class as the smallest class of any source" +
                 (f" with at least {small} (a smaller source gives all it has)" if small else ""))
    else:
        words = "balanced per source by undersampling, each source as many as it has"
    cap = balancing.get("per_class")
    return words + (f", at most {cap} per class" if cap else "")


def model_card(summary: dict) -> str:
    """The model card shipped beside a model file, from its training report's summary."""
    v = summary["validation"]["group"]
    grouped = v["threshold_0.5"]["all"]
    unseen = summary.get("unseen_camera") or {}
    per_source = ", ".join(f"{k} {grouped[k]['balanced_accuracy']:.3f}"
                           for k in sorted(grouped) if isinstance(grouped[k], dict)
                           and k != "pooled")
    lines = [
        f"# Model card: {Path(summary['model_file']).name}",
        "",
        f"- **What**: classifies an ORB keypoint as sky (p >= `sky_threshold`) from "
        f"{len(summary['feature_names'])} features of feature schema "
        f"`{summary.get('feature_schema', '')}`: {_feature_families(summary['feature_names'])} "
        "(no pixel position, no descriptor bits).",
        f"- **Model**: {summary['estimator']} {summary['best_params']}; {summary['n_trees']} "
        f"trees, depth {summary['depth']}, {summary['n_nodes']} nodes, "
        f"{summary['model_bytes']} bytes, stored as node arrays (no pickled estimator). Content "
        f"SHA-256 `{summary['sha256']}`. Operating threshold (the node's default "
        f"`sky_threshold`): {summary['operating_threshold']:.2f}.",
        f"- **ORB settings of training**: {summary['orb']}.",
        "- **Made by**: the commands of docs/training-your-own-camera.md (`--mono` for the mono "
        "model, `--copies` for the blur model); this card by "
        "`sky-filter-train card "
        f"{summary.get('report_path', 'docs/reports/model_report/report.json')}` from the report "
        "and "
        "the file.",
        f"- **Input**: {summary.get('input', 'colour')} frames"
        + (" (colour input is greyed first)" if summary.get("input") == "mono" else "") + ".",
        f"- **Training data**: `{summary['data']}`, {summary['images']} real photos, "
        f"{summary['keypoints']} labelled keypoints (void dropped), sources "
        f"{', '.join(summary['sources'])}; {_balancing_words(summary.get('balancing'))}. Label "
        f"convention: **{summary.get('label_convention', 'as-labelled')}**"
        + (" (every mask relabelled as CamVid and ADE20K label trees: the sky seen between "
           "branches counts as tree; docs/accuracy.md)"
           if summary.get("label_convention") == "tree" else " (the masks as they are)") + "."
        + (f" Trained also on blurred copies of its training images (`--copies`, "
           f"{summary['training_copies']}: {summary['training_copy_rows']} of the "
           f"{summary['balanced_training_rows']} balanced rows)."
           if summary.get("training_copies") else ""),
        f"- **Terms of the data**: {summary.get('terms') or 'see the README (data)'}. "
        "This model file "
        "is made from them and is for research use.",
        f"- **Seen cameras** (grouped split, held-out groups "
        f"{', '.join(summary['validation_groups'])}; all keypoints, centre-pixel label, "
        f"threshold 0.5): mean of per-source balanced accuracy "
        f"**{grouped['mean_per_source_balanced_accuracy']:.3f}**; {per_source}.",
    ]
    if unseen:
        held = ", ".join(f"{k} {h['all']['balanced_accuracy']:.3f} (AUC "
                         f"{h['all']['roc_auc']:.3f}, non-sky kept {h['all']['non_sky_kept']:.2f},"
                         f" sky removed {h['all']['sky_removed']:.2f})"
                         for k, h in sorted(unseen["loso"].items()))
        seeds = unseen.get("seed_spread")
        spread = (f"; over {len(seeds['seeds'])} random seeds {_range(seeds['loso_mean'])} "
                  f"(lowest {_range(seeds['loso_min'])})" if seeds else "")
        lines.append(f"- **Unseen cameras** (leave-one-source-out: each source scored by a model "
                     f"fitted without it): mean of per-source balanced accuracy "
                     f"**{unseen['loso_mean']:.3f}** (lowest {unseen['loso_min']:.3f}){spread}; "
                     f"{held}.")
    mask = summary.get("mask") or {}
    mask_report = summary.get("mask_report_path", "docs/reports/mask_report/mask_report.md")
    if mask:
        lines.append(f"- **Dense mask forest** (`~/mask`, cells of {mask['cell_px']} px, cell "
                     f"features `{mask['schema']}`): {mask['n_trees']} trees of depth "
                     f"{mask['depth']} {mask['hyperparameters']}, trained by "
                     "`sky-filter-train mask` on the same data and grouped split (validation "
                     f"groups {', '.join(mask['validation_groups'])}); operating threshold "
                     f"(the node's default `mask.threshold`, its no-harm point) "
                     f"{float(mask.get('operating_threshold', 0.5)):.2f}; its accuracy per "
                     f"source, seen and left out: `{mask_report}`.")
    lines += [f"- Predict time {summary['predict_ms_per_2000']:.2f} ms per 2000 keypoints "
              "(numpy, one thread, measured when the model was trained; today's cost per "
              "frame: docs/speed.md). Full report: "
              f"`{Path(summary.get('report_path', 'docs/reports/model_report/report.json')).parent}"
              "/report.md`.",
              "- **Limits**: see docs/accuracy.md (where it still fails)."]
    return "\n".join(lines) + "\n"
