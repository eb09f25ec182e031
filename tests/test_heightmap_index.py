"""The height map's cell index: every point lands in the cell floor(x / r), floor(y / r), on
either side of the origin (the chunk arithmetic is by shifts and masks)."""

from __future__ import annotations

import numpy as np

from offroad_data.mapping.heightmap import CHUNK, HeightMap


def test_each_point_lands_in_its_cell_on_both_sides_of_zero():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-40.0, 40.0, (5000, 2))
    xy[:50] = rng.integers(-160, 160, (50, 2)) * 0.25  # on cell and chunk edges exactly
    xy[50:60] = [[-1e-9, 1e-9]] * 10  # just either side of 0
    hm = HeightMap()
    flat = hm._flat(xy, create=True)
    assert (flat >= 0).all()
    chunk_of = {s: c for c, s in hm._slot.items()}
    slot, local = np.divmod(flat, CHUNK * CHUNK)
    ci = np.array([chunk_of[s][0] for s in slot])
    cj = np.array([chunk_of[s][1] for s in slot])
    i = ci * CHUNK + local % CHUNK  # cells are column-major within a chunk
    j = cj * CHUNK + local // CHUNK
    np.testing.assert_array_equal(i, np.floor(xy[:, 0] / 0.25).astype(np.int64))
    np.testing.assert_array_equal(j, np.floor(xy[:, 1] / 0.25).astype(np.int64))
    again = hm._flat(xy[::-1], create=False)  # the same cells, found without creating
    np.testing.assert_array_equal(again, flat[::-1])
    assert (hm._flat(np.array([[500.0, 500.0]]), create=False) == -1).all()
