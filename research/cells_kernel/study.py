"""Would the mask's cell maps compiled in C cost less than OpenCV's passes?

    .venv/bin/python research/cells_kernel/study.py ../shared/data [--out work/cells_kernel]
        [--frames 8] [--repeats 20]

Builds ``_cells_kernel.c`` (beside this file) with the standard toolchain into ``--out``,
checks that it gives the bytes of ``dense_mask.cell_maps`` (the product's OpenCV passes: the
cells' mean colour, grey statistics, gradient and FAST corner counts) on frames of every source
at 1280x966 and at their own size and on noise, then times both on the 1280x966 frames, one
thread, median ms per frame per source, twice: the whole maps, and the maps without FAST (the
kernel skips it; OpenCV's FAST then still runs beside it).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from setuptools import Distribution, Extension

from sky_filter_ros import process_memory
from sky_filter_ros.filter import dense_mask

HERE = Path(__file__).resolve().parent
#: the package's kernels, whose buffer check (_kernel_buffers.h) this one includes
KERNELS = HERE.parents[1] / "sky_filter_ros" / "filter"
SIZE = (1280, 966)
#: a threshold above 255 makes the kernel skip FAST
NO_FAST = 256


def build(out: Path):
    """The compiled kernel, built with -O3 into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    dist = Distribution({"ext_modules": [Extension(
        "_cells_kernel", [str(HERE / "_cells_kernel.c")], extra_compile_args=["-O3"],
        include_dirs=[str(KERNELS)], depends=[str(KERNELS / "_kernel_buffers.h")])]})
    cmd = dist.get_command_obj("build_ext")
    cmd.build_lib, cmd.build_temp = str(out), str(out / "tmp")
    cmd.ensure_finalized()
    cmd.run()
    sys.path.insert(0, str(out))
    return importlib.import_module("_cells_kernel")


def kernel_maps(kernel, quarter: np.ndarray, rows: int, cols: int,
                threshold: int = dense_mask.CORNER_THRESHOLD) -> dense_mask.CellMaps:
    cell = np.empty((rows, cols, 3), np.uint8)
    stats = np.empty((rows, cols, 3), np.float32)
    counts = np.empty((rows, cols), np.float32)
    n = kernel.cell_maps(quarter, quarter.shape[1], rows, cols, threshold, cell, stats, counts)
    return dense_mask.CellMaps(cell, stats, counts, n)


def same(a: dense_mask.CellMaps, b: dense_mask.CellMaps) -> bool:
    return (np.array_equal(a.cell, b.cell) and np.array_equal(a.stats, b.stats)
            and np.array_equal(a.corners, b.corners) and a.n_corners == b.n_corners)


def frames(data: Path, per_source: int) -> dict[str, list[np.ndarray]]:
    out: dict[str, list[np.ndarray]] = {}
    for source in sorted(p for p in data.iterdir() if (p / "images").is_dir()):
        paths = sorted((source / "images").iterdir())
        out[source.name] = [cv2.imread(str(p)) for p in
                            paths[:: max(len(paths) // per_source, 1)][:per_source]]
    return out


def median_ms(fn, quarters: list[np.ndarray], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        for q in quarters:
            t = time.perf_counter()
            fn(q)
            times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path)
    parser.add_argument("--out", type=Path, default=Path("work/cells_kernel"))
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    process_memory.reuse_frame_buffers()
    cv2.setNumThreads(1)
    kernel = build(args.out)
    by_source = frames(args.data, args.frames)
    rng = np.random.default_rng(0)
    checks = [im for ims in by_source.values() for im in ims]
    checks += [cv2.resize(im, SIZE, interpolation=cv2.INTER_AREA) for im in checks]
    checks += [rng.integers(0, 256, (int(h), int(w), 3), dtype=np.uint8)
               for h, w in rng.integers(24, 400, (10, 2))]
    unequal = 0
    for im in checks:
        rows, cols = dense_mask.grid_shape(*im.shape[:2])
        quarter = np.ascontiguousarray(dense_mask.quarter_of(im))
        if quarter.shape[0] >= rows * 4 and quarter.shape[1] >= cols * 4:
            unequal += not same(dense_mask.cell_maps(quarter, rows, cols),
                                kernel_maps(kernel, quarter, rows, cols))
    print(f"{len(checks)} images: the kernel's maps differ from OpenCV's on {unequal}")
    rows, cols = dense_mask.grid_shape(SIZE[1], SIZE[0])
    print(f"\nmedian ms per 1280x966 frame, one thread ({args.frames} frames, {args.repeats} "
          f"repeats)\n| source | OpenCV passes | kernel | OpenCV without FAST | kernel "
          f"without FAST |\n|---|---|---|---|---|")
    for name, ims in by_source.items():
        quarters = [np.ascontiguousarray(dense_mask.quarter_of(
            cv2.resize(im, SIZE, interpolation=cv2.INTER_AREA))) for im in ims]
        ms = [median_ms(lambda q: dense_mask.cell_maps(q, rows, cols), quarters, args.repeats),
              median_ms(lambda q: kernel_maps(kernel, q, rows, cols), quarters, args.repeats),
              median_ms(lambda q: dense_mask.cell_maps(q, rows, cols), quarters, args.repeats)
              - median_ms(lambda q: dense_mask.corners(cv2.cvtColor(q[:rows * 4, :cols * 4],
                                                                    cv2.COLOR_BGR2GRAY)),
                          quarters, args.repeats),
              median_ms(lambda q: kernel_maps(kernel, q, rows, cols, NO_FAST), quarters,
                        args.repeats)]
        print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in ms) + " |")
    return 1 if unequal else 0


if __name__ == "__main__":
    sys.exit(main())
