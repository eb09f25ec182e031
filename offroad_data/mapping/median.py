"""The running median of a 2-D grid, exactly ``scipy.ndimage.median_filter``'s and faster.

The median of an odd number of values is one of them, so any exact selection gives the same
value as scipy's: here ``np.partition`` over every cell's window, a band of rows at a time
(the windows of a band are copied side by side, at most ``BAND_ELEMENTS`` values). On the
pipeline's grids, whose nearest-filled cells give many equal values, it takes about half of
scipy's time (measured: 17 x 17 cells over the replay's 100 x 100 windows, 37 -> 21 ms;
9 x 9 over a 96 x 96 grid, the detectors' coarse ground, 10 -> 5 ms); on smooth data
without ties the two can be alike, and scipy's stays on 3 x 3 windows, where it is the faster.
"""

from __future__ import annotations

import numpy as np

BAND_ELEMENTS = 1 << 22  # values copied at once: 32 MiB of float64
_PAD = {"nearest": "edge", "reflect": "symmetric"}  # scipy's edge modes as np.pad's


def median_filter(a: np.ndarray, size: int, mode: str = "reflect") -> np.ndarray:
    """``scipy.ndimage.median_filter(a, size=size, mode=mode)`` of a 2-D array without NaN
    (infinities are fine), for an odd ``size`` and the modes ``"nearest"`` and
    ``"reflect"`` (scipy's default); of the input's dtype, as scipy's (float64 for a
    non-float input)."""
    a = np.asarray(a)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    if a.ndim != 2:
        raise ValueError(f"median_filter takes a 2-D array, got {a.ndim}-D")
    if size < 1 or size % 2 == 0:
        raise ValueError(f"median_filter takes an odd window size, got {size}")
    if mode not in _PAD:
        raise ValueError(f"median_filter mode must be one of {sorted(_PAD)}, got {mode!r}")
    if np.isnan(a).any():
        raise ValueError("median_filter takes no NaN (its median is not defined)")
    h, w = a.shape
    out = np.empty((h, w), a.dtype)
    if a.size == 0 or size == 1:
        out[...] = a
        return out
    half, mid = size // 2, size * size // 2
    padded = np.pad(a, half, mode=_PAD[mode])
    windows = np.lib.stride_tricks.sliding_window_view(padded, (size, size))  # (h, w, s, s)
    rows = max(1, BAND_ELEMENTS // (w * size * size))
    for r0 in range(0, h, rows):
        band = np.array(windows[r0:r0 + rows]).reshape(-1, size * size)  # partitioned in place
        band.partition(mid, axis=1)
        out[r0:r0 + rows] = band[:, mid].reshape(-1, w)
    return out
