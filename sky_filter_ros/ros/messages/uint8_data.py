"""The ``uint8[]`` fields of outgoing messages (Image.data, PointCloud2.data), filled in one copy.

Why array.array: the setter rosidl generates for a ``uint8[]`` field keeps an
``array.array('B')`` as it is and copies anything else into one. With ROS 2's own field check
switched on (``ROS_PYTHON_CHECK_FIELDS=1``, which robot developers set while debugging), it
first tests every element of anything else in Python: 430 ms for one 1280x966 BGR frame given
as bytes, against 0.2-0.4 ms for this array, so a node publishing bytes would fall behind the
camera whenever the check is on.
"""

from __future__ import annotations

import array
from typing import Any


def uint8_array(buffer: Any) -> array.array[int]:
    """An ``array.array('B')`` holding a copy of ``buffer`` (a C-contiguous numpy array, bytes
    or any object with the buffer protocol), byte for byte."""
    out = array.array("B")
    out.frombytes(memoryview(buffer).cast("B"))
    return out
