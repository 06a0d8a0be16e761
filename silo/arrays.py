"""Array type aliases used in annotations across the library.

The aliases name the element kind, not the shape: shapes and units stay in each function's
docstring. ``FloatArray`` accepts float32 and float64, since numpy arithmetic widens to
float64 while stored tensors and wire messages are float32.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.floating[Any]]
"""Positions (m), actions, observations, embeddings: any float precision."""

IntArray = NDArray[np.integer[Any]]
"""Indices and episode ids."""

BoolArray = NDArray[np.bool_]
"""Masks and per-step flags."""

ImageArray = NDArray[np.uint8]
"""Camera images, (H, W, 3) RGB or (H, W) gray, optionally with a leading N axis; 0..255."""

AnyArray = NDArray[Any]
"""An array whose element kind the caller decides (generic storage, decoders)."""

__all__ = ["AnyArray", "BoolArray", "FloatArray", "ImageArray", "IntArray"]
