"""The running median (``mapping.median``) against scipy's and against a brute force: the same
values exactly (a median of an odd count is one of the values: no rounding is involved)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from offroad_data.mapping import median
from offroad_data.mapping.median import median_filter


def _brute(a: np.ndarray, size: int, mode: str) -> np.ndarray:
    half = size // 2
    p = np.pad(a, half, mode={"nearest": "edge", "reflect": "symmetric"}[mode])
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out[i, j] = np.sort(p[i:i + size, j:j + size], axis=None)[size * size // 2]
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("mode", ["nearest", "reflect"])
def test_equals_scipy_and_brute_force(dtype, mode):
    rng = np.random.default_rng(3)
    for shape in [(1, 1), (1, 7), (5, 3), (23, 17)]:
        for size in (1, 3, 5, 9):
            # one decimal: many ties, as the nearest-filled cells of a height map give
            a = np.round(rng.normal(size=shape), 1).astype(dtype)
            a[rng.random(shape) < 0.1] = np.inf
            got = median_filter(a, size, mode)
            assert got.dtype == dtype
            np.testing.assert_array_equal(got, ndimage.median_filter(a, size=size, mode=mode))
            np.testing.assert_array_equal(got, _brute(a, size, mode))


def test_bands_join_seamlessly(monkeypatch):
    """Filtered a few rows at a time (a small band), the grid is the same."""
    rng = np.random.default_rng(4)
    a = np.cumsum(rng.normal(size=(41, 30)), axis=0)
    whole = median_filter(a, 17, "nearest")
    monkeypatch.setattr(median, "BAND_ELEMENTS", 3 * 30 * 17 * 17)
    np.testing.assert_array_equal(median_filter(a, 17, "nearest"), whole)
    np.testing.assert_array_equal(whole, ndimage.median_filter(a, size=17, mode="nearest"))


def test_bad_input():
    a = np.zeros((4, 4))
    with pytest.raises(ValueError, match="odd"):
        median_filter(a, 4)
    with pytest.raises(ValueError, match="mode"):
        median_filter(a, 3, "wrap")
    with pytest.raises(ValueError, match="2-D"):
        median_filter(np.zeros(4), 3)
    a[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        median_filter(a, 3)
