"""Streaming height map: per-cell statistics of the points of a drive on a 0.25 m world grid.

Cells are kept in chunks of 64 x 64 allocated where points fall, so memory grows with the
mapped area, not with the number of points or scans. Per cell: max height (the paper's
feature), min, mean, standard deviation (roughness), point count, the time of the first
return, and two free-space figures for negative-obstacle detection: how many rays passed over
the cell without ending there, and the lowest height at which one did (a pit in the shadow of
its rim has rays passing low over it and no returns from it). The map can be read at any
moment of the stream, so a window cut when the vehicle enters it holds what had been seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CHUNK = 64
_SHIFT = 6  # CHUNK == 2 ** _SHIFT: i >> _SHIFT is i // CHUNK, i & _LOW is i % CHUNK (i < 0 too)
_LOW = CHUNK - 1

@dataclass(frozen=True)
class HeightMapConfig:
    resolution: float = 0.25
    max_range: float = 35.0  # points farther from the sensor are not accumulated, metres
    min_range: float = 3.0  # nor nearer ones: the vehicle's own body (the ground there is blind)
    free_space: bool = True
    free_space_length: float = 6.0  # metres of each ray, before its end, marked as passed
    free_space_range: float = 25.0  # only rays ending this close to the sensor, metres
    free_space_rays: int = 1000  # rays per scan used for free space (a subsample)


class HeightMap:
    """Chunked accumulator; world cell (i, j) covers x in [i r, (i+1) r), y in [j r, (j+1) r)."""

    def __init__(self, config: HeightMapConfig | None = None) -> None:
        self.config = config or HeightMapConfig()
        self.res = self.config.resolution
        self._slot: dict[tuple[int, int], int] = {}
        self._cap = 0
        self._n = 0
        self._alloc(16)

    def _alloc(self, cap: int) -> None:
        shape = (cap, CHUNK * CHUNK)
        new = {
            "zmax": np.full(shape, -np.inf, np.float32),
            "zmin": np.full(shape, np.inf, np.float32),
            "zsum": np.zeros(shape, np.float64),
            "zsq": np.zeros(shape, np.float64),
            "count": np.zeros(shape, np.int32),
            "first": np.full(shape, np.iinfo(np.int64).max, np.int64),
            "pass_count": np.zeros(shape, np.int32),
            "pass_min": np.full(shape, np.inf, np.float32),
        }
        if self._cap:
            for k, v in new.items():
                v[: self._n] = getattr(self, "_" + k)[: self._n]
        for k, v in new.items():
            setattr(self, "_" + k, v)
        self._cap = cap

    @property
    def chunks(self) -> int:
        return self._n

    def _flat(self, xy: np.ndarray, create: bool) -> np.ndarray:
        """Flat index into the pools for each point (-1 where no chunk and not create)."""
        # column by column: numpy is several times slower on the strided (N, 2) view
        i = np.floor(xy[:, 0] / self.res).astype(np.int64)
        j = np.floor(xy[:, 1] / self.res).astype(np.int64)
        if len(i) == 0:
            return np.zeros(0, np.int64)
        ci, cj = i >> _SHIFT, j >> _SHIFT
        # Chunks touched by one scan form a small box: a dense lookup table, no sorting.
        i_lo, j_lo = int(ci.min()), int(cj.min())
        nj = int(cj.max()) - j_lo + 1
        key = (ci - i_lo) * nj + (cj - j_lo)
        present = np.flatnonzero(np.bincount(key))
        table = np.full(int(key.max()) + 1, -1, np.int64)
        for k in present.tolist():
            c = (k // nj + i_lo, k % nj + j_lo)
            s = self._slot.get(c)
            if s is None and create:
                if self._n == self._cap:
                    self._alloc(2 * self._cap)
                s = self._slot[c] = self._n
                self._n += 1
            table[k] = -1 if s is None else s
        slot = table[key]
        local = ((j & _LOW) << _SHIFT) | (i & _LOW)  # the cell within its chunk, column-major
        return np.where(slot < 0, -1, slot * CHUNK * CHUNK + local)

    def add(self, points: np.ndarray, sensor: np.ndarray, t_ns: int) -> int:
        """Accumulate world points (N, 3) seen from ``sensor`` (3,) at ``t_ns``; returns N used."""
        d2 = (points[:, 0] - sensor[0]) ** 2 + (points[:, 1] - sensor[1]) ** 2
        # np.compress: the rows picked as boolean indexing picks them, in a third of its time
        pts = np.compress((d2 <= self.config.max_range**2) & (d2 >= self.config.min_range**2),
                          points, axis=0)
        if len(pts) == 0:
            return 0
        flat = self._flat(pts, create=True)
        z = np.ascontiguousarray(pts[:, 2])
        z32 = z.astype(np.float32)
        np.maximum.at(self._zmax.reshape(-1), flat, z32)
        np.minimum.at(self._zmin.reshape(-1), flat, z32)
        # Sums by bincount over the touched span of the pools (much cheaper than add.at).
        lo = int(flat.min())
        local = flat - lo
        span = int(local.max()) + 1
        sl = slice(lo, lo + span)
        self._count.reshape(-1)[sl] += np.bincount(local, minlength=span).astype(np.int32)
        self._zsum.reshape(-1)[sl] += np.bincount(local, weights=z, minlength=span)
        self._zsq.reshape(-1)[sl] += np.bincount(local, weights=z * z, minlength=span)
        first = self._first.reshape(-1)
        first[flat] = np.minimum(first[flat], np.int64(t_ns))
        if self.config.free_space:
            self._add_free_space(pts, sensor)
        return len(pts)

    def _add_free_space(self, pts: np.ndarray, sensor: np.ndarray) -> None:
        cfg = self.config
        ends = pts[:: max(1, len(pts) // (2 * cfg.free_space_rays))]
        near = (ends[:, 0] - sensor[0]) ** 2 + (ends[:, 1] - sensor[1]) ** 2
        ends = np.compress(near <= cfg.free_space_range**2, ends, axis=0)
        vec = sensor[None, :] - ends
        horiz = np.hypot(vec[:, 0], vec[:, 1])
        ok = horiz > 2 * self.res
        ends, vec = np.compress(ok, ends, axis=0), np.compress(ok, vec, axis=0)
        horiz = horiz[ok]
        n_steps = int(cfg.free_space_length / self.res)
        # Samples every cell back from the end, skipping the end's own cell.
        s = (np.arange(1, n_steps + 1) * self.res)[None, :]
        frac = np.minimum(s / horiz[:, None], 1.0)
        valid = s < horiz[:, None]
        samples = ends[:, None, :] + frac[..., None] * vec[:, None, :]
        samples = np.compress(valid.ravel(), samples.reshape(-1, 3), axis=0)
        if len(samples) == 0:
            return
        flat = self._flat(samples, create=False)
        hit = flat >= 0
        flat = flat[hit]
        if len(flat) == 0:
            return
        lo = int(flat.min())
        span = int(flat.max()) - lo + 1
        self._pass_count.reshape(-1)[lo:lo + span] += np.bincount(
            flat - lo, minlength=span).astype(np.int32)
        np.minimum.at(self._pass_min.reshape(-1), flat, samples[hit, 2].astype(np.float32))

    def extent(self) -> tuple[int, int, int, int]:
        """Cell index bounds (i0, j0, i1, j1), inclusive-exclusive, of all chunks."""
        keys = np.array(list(self._slot), dtype=np.int64).reshape(-1, 2)
        if len(keys) == 0:
            return 0, 0, 0, 0
        return (int(keys[:, 0].min() * CHUNK), int(keys[:, 1].min() * CHUNK),
                int((keys[:, 0].max() + 1) * CHUNK), int((keys[:, 1].max() + 1) * CHUNK))

    def sample(self, xy: np.ndarray) -> dict[str, np.ndarray]:
        """The channels at world points (N, 2), as of now; unmapped cells read as unobserved."""
        flat = self._flat(np.asarray(xy, dtype=np.float64).reshape(-1, 2), create=False)
        have = flat >= 0
        f = np.where(have, flat, 0)

        def get(pool: np.ndarray, empty: float) -> np.ndarray:
            return np.where(have, pool.reshape(-1)[f], empty)

        count = get(self._count, 0).astype(np.int32)
        seen = count > 0
        n = np.maximum(count, 1)
        mean = get(self._zsum, 0.0) / n
        var = np.maximum(get(self._zsq, 0.0) / n - mean * mean, 0.0)
        return {
            "max": np.where(seen, get(self._zmax, np.nan), np.nan).astype(np.float32),
            "min": np.where(seen, get(self._zmin, np.nan), np.nan).astype(np.float32),
            "mean": np.where(seen, mean, np.nan).astype(np.float32),
            "std": np.where(seen, np.sqrt(var), np.nan).astype(np.float32),
            "count": count,
            "observed": seen.astype(np.uint8),
            "first_seen_ns": np.where(seen, get(self._first, 0), 0).astype(np.int64),
            "pass_count": get(self._pass_count, 0).astype(np.int32),
            "pass_min": get(self._pass_min, np.nan).astype(np.float32),
        }

    def to_grid(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Every channel over the mapped extent, north-up, and its T_world_grid (3x3)."""
        i0, j0, i1, j1 = self.extent()
        w, h = i1 - i0, j1 - j0
        cols = np.arange(w) + i0 + 0.5
        rows = j1 - 0.5 - np.arange(h)  # row 0 at the north edge
        cx, ry = np.meshgrid(cols * self.res, rows * self.res)
        grids = self.sample(np.stack([cx.ravel(), ry.ravel()], 1))
        T = np.array([[self.res, 0.0, i0 * self.res], [0.0, -self.res, j1 * self.res],
                      [0.0, 0.0, 1.0]])
        return {k: v.reshape(h, w) for k, v in grids.items()}, T
