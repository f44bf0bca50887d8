"""Type stub of the compiled full-size pass of the dense mask (``_mask_kernel.c``)."""

import numpy as np

def usable(p8: np.ndarray, rows: int, cols: int, cell: int, level: int, fov: np.ndarray | None,
           out: np.ndarray, height: int, width: int) -> None: ...
