"""The accuracy half of the cost frontier, read from the training reports that
``research/cost_frontier/run.sh`` made (and the shipped model's): one row per model.

    .venv/bin/python research/cost_frontier/table.py REPORT.json [REPORT.json ...] > table.md

Left out: each source scored by fits without it, over the report's seeds (its "How far these
figures move" section); grouped: the validation groups at threshold 0.5. ROC AUC is the mean
over the seeds per source; its lowest source is named, since the unseen-camera issue asks for
0.90 on every one.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def row(report: dict) -> str:
    spread = report["unseen_camera"]["seed_spread"]
    means, lows = spread["loso_mean"], spread["loso_min"]
    per_source = spread["per_source"]
    auc = {s: float(np.mean(v["roc_auc"])) for s, v in per_source.items()}
    kept = {s: float(np.mean(v["non_sky_kept"])) for s, v in per_source.items()}
    removed = {s: float(np.mean(v["sky_removed"])) for s, v in per_source.items()}
    worst_auc = min(auc, key=auc.__getitem__)
    grouped = report["validation"]["group"]["threshold_0.5"]["all"]
    return (f"| {report['name']} | {len(report['feature_names'])} | {report['n_trees']} x "
            f"depth {report['depth']} | {np.mean(means):.3f} ({min(means):.3f}-{max(means):.3f}) "
            f"| {min(lows):.3f}-{max(lows):.3f} | {min(auc.values()):.3f} ({worst_auc}) | "
            f"{min(kept.values()):.2f}-{max(kept.values()):.2f} | "
            f"{min(removed.values()):.2f}-{max(removed.values()):.2f} | "
            f"{grouped['mean_per_source_balanced_accuracy']:.3f} |")


def main(paths: list[str]) -> int:
    print("| model | features | forest | left out: mean balanced accuracy over seeds (range) | "
          "left out: lowest source (range) | left out: lowest ROC AUC | left out: non-sky kept "
          "(sources) | left out: sky removed (sources) | grouped |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in paths:
        print(row(json.loads(Path(path).read_text())))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
