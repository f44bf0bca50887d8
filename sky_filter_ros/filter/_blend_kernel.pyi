"""Type stub of the compiled blend of the masked image (``_blend_kernel.c``)."""

import numpy as np

def blend(image: np.ndarray, fill: np.ndarray, weight: np.ndarray, out: np.ndarray,
          channels: int) -> None: ...
