"""Seamless, deterministic value noise: the same (x, y, seed) always gives the same value.

The world is evaluated tile by tile as the vehicle drives, so every random field is a pure
function of position rather than a precomputed array.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(z: np.ndarray) -> np.ndarray:
    # splitmix64 finaliser: a good avalanche for integer lattice hashes.
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def lattice_hash(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Uniform values in [-1, 1) for integer lattice points (ix, iy), keyed by seed."""
    with np.errstate(over="ignore"):
        h = ix.astype(np.int64).view(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
        h = _mix(h ^ (iy.astype(np.int64).view(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)))
        h = _mix(h ^ np.uint64(seed & 0xFFFFFFFFFFFFFFFF))
    return (h >> np.uint64(11)).astype(np.float64) * (2.0 / 2**53) - 1.0


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def value_noise(x: np.ndarray, y: np.ndarray, *, wavelength: float, seed: int) -> np.ndarray:
    """Smooth noise in [-1, 1] with features about ``wavelength`` metres across."""
    u = np.asarray(x, dtype=np.float64) / wavelength
    v = np.asarray(y, dtype=np.float64) / wavelength
    iu = np.floor(u)
    iv = np.floor(v)
    fu = _fade(u - iu)
    fv = _fade(v - iv)
    iu = iu.astype(np.int64)
    iv = iv.astype(np.int64)
    a, b, c, d = _corners(iu, iv, seed)
    return (a + (b - a) * fu) * (1.0 - fv) + (c + (d - c) * fu) * fv


def _corners(iu: np.ndarray, iv: np.ndarray, seed: int
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The lattice values at the four corners (iu, iv), (iu + 1, iv), (iu, iv + 1) and
    (iu + 1, iv + 1) of every point's cell. Where the points' cells span a lattice block no
    larger than the points (a grid finer than the noise: tiles, truth grids), the block is
    hashed once and the corners are looked up in it; the values are the same."""
    if iu.size:
        u0, v0 = int(iu.min()), int(iv.min())
        nu, nv = int(iu.max()) - u0 + 2, int(iv.max()) - v0 + 2
        if nu * nv <= iu.size:
            table = lattice_hash(np.arange(u0, u0 + nu)[None, :],
                                 np.arange(v0, v0 + nv)[:, None], seed).ravel()
            at = (iv - v0) * nu + (iu - u0)
            return table[at], table[at + 1], table[at + nu], table[at + nu + 1]
    return (lattice_hash(iu, iv, seed), lattice_hash(iu + 1, iv, seed),
            lattice_hash(iu, iv + 1, seed), lattice_hash(iu + 1, iv + 1, seed))


def fbm(x: np.ndarray, y: np.ndarray, *, wavelength: float, octaves: int, seed: int,
        gain: float = 0.5) -> np.ndarray:
    """Fractal sum of ``octaves`` value-noise layers, normalised to about [-1, 1]."""
    total = np.zeros(np.broadcast(x, y).shape)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        total += amp * value_noise(x, y, wavelength=wavelength / 2**k, seed=seed * 131 + k)
        norm += amp
        amp *= gain
    return total / norm


def noise_1d(s: np.ndarray, *, wavelength: float, seed: int) -> np.ndarray:
    """Smooth 1-D noise in [-1, 1] along an arc length ``s``."""
    s = np.asarray(s, dtype=np.float64)
    return value_noise(s, np.zeros_like(s), wavelength=wavelength, seed=seed)
