"""Array aliases that keep signatures short (after trimesh's ``typed.py``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
#: 4×4 homogeneous transform, named after its frames in variables (``T_world_object``).
Transform = NDArray[np.float64]
Vector3 = NDArray[np.float64]
AnyArray = NDArray[Any]

__all__ = ["AnyArray", "ArrayLike", "BoolArray", "FloatArray", "IntArray", "Transform", "Vector3"]
