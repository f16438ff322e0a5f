"""Figures the benchmarks share (dev-only, not shipped): Pearson's r over the frames both series have."""
from __future__ import annotations

import numpy as np


def pearson(a, b) -> float:
    """Pearson's r of ``a`` and ``b`` over the entries finite in both; NaN with fewer than 3 such entries or
    when either series is constant there."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or a[ok].std() < 1e-12 or b[ok].std() < 1e-12:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])
