"""The SLAM judge: ORB-SLAM3 (monocular, CPU) on a real sequence, raw against masked, many runs.

Label agreement is a proxy; what a user runs this package for is a vSLAM that tracks more
reliably and drifts less. ORB-SLAM3 is multi-threaded and not deterministic, so every
condition runs ``--runs`` times from a fresh start, interleaved (run 1 of every condition, in a
shuffled order, then run 2 ...), so that machine load falls on all alike; medians and spread
are reported. Use ``scripts/slam_eval.sh``, which installs the optional tool first.

    python benchmarks/slam_eval.py SEQUENCE_DIR [--runs N] [--out DIR] [--vocabulary PATH]
        [--first I --count N] [--sweep] [--live]

SEQUENCE_DIR: ``images/``, ``timestamps.txt``, ``groundtruth_tum.txt`` (optional: without it
no ATE) and ``calib.yaml`` (width, height, fps, camera_matrix, distortion), as in
``shared/sequences``. Writes OUT/summary.json, OUT/summary.md, OUT/trajectories.png and
OUT/masks.png (what the masked condition took on three frames).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from slam import conditions, report, vocabulary  # noqa: E402
from slam.sequence import Sequence  # noqa: E402

ONE_RUN = ROOT / "benchmarks" / "slam" / "one_run.py"
#: the settings a user would tune, swept with --sweep (one at a time, beside the defaults)
SWEEP = {"mask.threshold": (0.5, 0.75), "mask.dilate_px": (8,)}


def _vocabulary(args: argparse.Namespace) -> Path:
    if args.vocabulary:
        return Path(args.vocabulary)
    data = Path(args.vocabulary_images)
    images = sorted(p for p in data.glob("*/images/*") if p.is_file())
    if not images:
        raise SystemExit(f"slam_eval: no images under {data}/*/images/ to build a vocabulary "
                         "from: give --vocabulary-images or --vocabulary ORBvoc.txt")
    cache = ROOT / "work" / "slam" / f"vocabulary_{data.name}_k{vocabulary.K}"\
        f"L{vocabulary.LEVELS}_seed0.txt"
    if not cache.is_file():
        print(f"building the vocabulary from {len(images)} images of {data} "
              f"(cached in {cache}) ...", flush=True)
    return vocabulary.ensure(cache, images)


def _prepare(seq: Sequence, args: argparse.Namespace, work: Path) -> list[conditions.Prepared]:
    prepared = [conditions.prepare_raw(seq, work)]
    masked = conditions.prepare_masked(seq, work, keep_masks=work / "masks")
    prepared.append(masked)
    prepared.append(conditions.prepare_static(seq, work, masked.summary()
                                              ["masked_share_median"]))
    if args.sweep:
        for name, values in SWEEP.items():
            for value in values:
                label = f"masked_{name.split('.')[-1]}_{value:g}"
                prepared.append(conditions.prepare_masked(seq, work, label, {name: value}))
    for spec in args.condition:
        label, _, pairs = spec.partition(":")
        values: dict[str, object] = {}
        for pair in filter(None, pairs.split(",")):
            key, _, text = pair.partition("=")
            values[key] = yaml.safe_load(text)  # 0.7 -> float, 8 -> int, forward -> str
        # a gravity condition reads each frame's up from the sequence's GPS/INS (oxts/)
        gravity = seq.gravity_from_oxts() if values.get("camera.orientation") == "gravity" \
            else None
        prepared.append(conditions.prepare_masked(seq, work, f"masked_{label}", values,
                                                  keep_masks=work / f"masks_{label}",
                                                  gravity=gravity))
        conditions.figure(seq, work / f"masks_{label}", Path(args.out) / f"masks_{label}.png",
                          [0, len(seq.images) // 2, len(seq.images) - 1])
    n = len(seq.images)
    conditions.figure(seq, work / "masks", Path(args.out) / "masks.png",
                      [0, n // 2, n - 1])
    return prepared


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sequence")
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--out", default=None, help="default work/slam_eval/<sequence name>")
    p.add_argument("--vocabulary", help="an ORB vocabulary (ORBvoc.txt); default: one built "
                   "from --vocabulary-images, cached")
    p.add_argument("--vocabulary-images", default=str(ROOT.parent / "shared" / "data"))
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--count", type=int, default=0, help="frames (0: all)")
    p.add_argument("--sweep", action="store_true", help="also the masked condition with "
                   "mask.threshold 0.65 / 0.8, mask.dilate_px 8 and sky_threshold 0.7 (the "
                   "keypoint decisions vote on the mask's cells)")
    p.add_argument("--condition", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="one more masked condition with these node parameters, e.g. "
                   "forward:camera.orientation=forward")
    p.add_argument("--live", action="store_true", help="also the frames through the live "
                   "node over DDS (masked_live)")
    p.add_argument("--domain-id", type=int, default=77)
    p.add_argument("--seed", type=int, default=0, help="the order of the interleaved runs")
    args = p.parse_args(argv)
    seq = Sequence.open(args.sequence, args.first, args.count)
    name = Path(args.sequence).resolve().name
    out = Path(args.out or ROOT / "work" / "slam_eval" / name)
    out.mkdir(parents=True, exist_ok=True)
    args.out = str(out)
    vocab = _vocabulary(args)
    work = out / "frames"
    shutil.rmtree(work, ignore_errors=True)
    started = time.monotonic()
    prepared = _prepare(seq, args, work)
    stamps = {c.name: list(range(len(seq.images))) for c in prepared}
    if args.live:
        from slam import live

        returned = live.masked_frames(seq, work / "masked_live", args.domain_id)
        # the node's frames: what their mask took is the offline masked condition's
        prepared.append(conditions.Prepared("masked_live", work / "masked_live",
                                            prepared[1].masked_share, {"route": "live node"}))
        stamps["masked_live"] = returned
        same = conditions.identical_frames(work / "masked_live", work / "masked", returned)
        print(f"live node: {len(returned)} of {len(seq.images)} frames came back, {same} "
              "identical to the offline masked frames", flush=True)
    for c in prepared:
        (work / f"{c.name}.stamps").write_text(
            "\n".join(f"{seq.stamps[i]:.6f}" for i in stamps[c.name]))
    settings = seq.orb_slam3_settings(work / "orb_slam3.yaml")
    print(f"prepared {len(prepared)} conditions in {time.monotonic() - started:.0f} s",
          flush=True)
    rng = random.Random(args.seed)
    results: dict[str, list[dict]] = {c.name: [] for c in prepared}
    run_files: dict[str, list[Path]] = {c.name: [] for c in prepared}
    for run in range(args.runs):
        order = list(prepared)
        rng.shuffle(order)
        for c in order:
            path = out / "runs" / f"{c.name}_{run:02d}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            done = subprocess.run([sys.executable, str(ONE_RUN), str(c.frames),
                                   str(work / f"{c.name}.stamps"), str(vocab), str(settings),
                                   str(path)], capture_output=True, text=True, timeout=1800)
            if done.returncode != 0 or not path.is_file():  # a crash is a run that tracked nothing
                path.write_text(json.dumps({"frames": [], "ms_per_frame": 0.0,
                                            "crashed": done.returncode}))
            metrics = report.run_metrics(json.loads(path.read_text()), seq.groundtruth)
            if stamps[c.name] != stamps["raw"]:  # frames that never came back count as lost
                metrics["tracked_share"] = round(metrics["tracked_share"] * len(stamps[c.name])
                                                 / len(seq.images), 4)
            metrics["crashed"] = done.returncode != 0
            results[c.name].append(metrics)
            run_files[c.name].append(path)
            print(f"run {run + 1}/{args.runs} {c.name}: tracked {metrics['tracked_share']:.2f}, "
                  f"resets {metrics['map_resets']}, ATE {metrics['ate_rmse_m']}", flush=True)
    summary = {"sequence": name, "frames": len(seq.images), "runs": args.runs,
               "vocabulary": str(vocab.name), "seconds": round(time.monotonic() - started),
               "conditions": {}}
    for c in prepared:
        summary["conditions"][c.name] = {**c.summary(), **report.condition_summary(
            results[c.name])}
        if c.name == "masked_live":
            summary["conditions"][c.name]["frames_returned"] = len(stamps[c.name])
            summary["conditions"][c.name]["frames_identical_to_offline"] = \
                conditions.identical_frames(work / "masked_live", work / "masked",
                                            stamps[c.name])
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text(report.markdown(summary))
    report.plot(summary, run_files, seq.groundtruth, out / "trajectories.png")
    print(report.markdown(summary))
    print(f"wrote {out}/summary.json, summary.md, trajectories.png, masks.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
