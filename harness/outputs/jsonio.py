"""JSON for reports and benchmarks: numpy types to plain Python, NaN and inf to null."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def jsonable(x):
    """``x`` with dicts, lists, tuples, numpy arrays and scalars made JSON-ready (non-finite -> None)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.floating, float)):
        f = float(x)
        return f if math.isfinite(f) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x
