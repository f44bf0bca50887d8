"""Type stub of the compiled patch statistics of the keypoint features (``_patch_kernel.c``)."""

import numpy as np

def box_stats(image: np.ndarray, height: int, width: int, channels: int, xs: np.ndarray,
              ys: np.ndarray, radius: int, mean: np.ndarray, std: np.ndarray, stride: int,
              column: int) -> None: ...
def gather(image: np.ndarray, height: int, width: int, xs: np.ndarray, ys: np.ndarray,
           radius: int, patch: np.ndarray) -> None: ...
def patch_stats(patch: np.ndarray, pixels: int, mean: np.ndarray, std: np.ndarray, stride: int,
                column: int) -> None: ...
def edge_sums(grey: np.ndarray, height: int, width: int, xs: np.ndarray, ys: np.ndarray,
              gradient_sum: np.ndarray, gradient_max: np.ndarray,
              laplacian_sum: np.ndarray) -> None: ...
