"""Array types of the package's annotations, defined once (numpy typing).

Inputs that accept lists or arrays are annotated ``npt.ArrayLike`` (``import numpy.typing as
npt``); arrays the package computes and returns are :data:`FloatArray` (or :data:`BoolArray`
for masks).
"""
from __future__ import annotations

import numpy as np
import numpy.typing as npt

#: a float64 array of any shape
FloatArray = npt.NDArray[np.float64]
#: a boolean array of any shape (masks)
BoolArray = npt.NDArray[np.bool_]
