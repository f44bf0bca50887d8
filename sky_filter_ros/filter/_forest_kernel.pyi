"""Type stub of the compiled forest walk (``_forest_kernel.c``)."""

import numpy as np

def leaf_sums(xt: np.ndarray, feature: np.ndarray, threshold: np.ndarray, value: np.ndarray,
              base: np.ndarray, depth: int, out: np.ndarray) -> None: ...
