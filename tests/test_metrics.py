"""Path figures: Hausdorff distance, and direction changes per metre against hand counts."""

from __future__ import annotations

import numpy as np
import pytest

from offroad_irl.metrics import hausdorff, spearman, turns_per_metre


def test_turns_per_metre_counts_direction_changes():
    straight = np.array([[10 - k, 5, 2] for k in range(9)])  # 8 steps up, 2 m at 0.25 m
    assert turns_per_metre(straight, 0.25) == 0.0
    # up, up-right, up, up-right, ...: every step after the first changes direction
    zig = [[10, 5, 2]]
    for k in range(8):
        r, c, _ = zig[-1]
        zig.append([r - 1, c + (k % 2), 2])
    zig = np.array(zig)
    length = sum(np.hypot(*(b[:2] - a[:2])) for a, b in zip(zig[:-1], zig[1:], strict=True))
    assert turns_per_metre(zig, 0.25) == pytest.approx(7 / (length * 0.25))
    # one turn of 45 degrees, then straight on; a repeated state (no move) is no turn
    bend = np.array([[5, 0, 0], [5, 1, 0], [5, 1, 0], [4, 2, 1], [3, 3, 1]])
    assert turns_per_metre(bend, 1.0) == pytest.approx(1 / (1 + 2 * np.sqrt(2)))
    assert turns_per_metre(straight[:2], 0.25) == 0.0


def test_hausdorff_is_symmetric_and_zero_on_the_same_cells():
    a = np.array([[0, 0, 0], [1, 1, 0], [2, 2, 0]])
    b = np.array([[0, 3, 0], [2, 2, 0]])
    assert hausdorff(a, a) == 0.0
    # (0, 0) is 2 sqrt 2 from its nearest cell of b, the farthest of any cell from the other path
    assert hausdorff(a, b) == hausdorff(b, a) == pytest.approx(np.hypot(2, 2))


def test_spearman_against_hand_cases_and_scipy():
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [9, 1, 0, -5]) == pytest.approx(-1.0)
    assert spearman([1, 2, 3], [5, 5, 5]) is None and spearman([1, 2], [1, 2]) is None
    # ties: ranks a = (1, 2.5, 2.5, 4), b = (1, 2, 3, 4): Pearson of the ranks by hand
    ra, rb = np.array([1, 2.5, 2.5, 4]), np.array([1, 2, 3, 4.0])
    ra, rb = ra - ra.mean(), rb - rb.mean()
    want = (ra @ rb) / np.sqrt((ra @ ra) * (rb @ rb))
    assert spearman([0, 1, 1, 2], [3, 4, 5, 6]) == pytest.approx(want)
    from scipy.stats import spearmanr

    rng = np.random.default_rng(1)
    a = rng.integers(0, 6, 200)
    b = a + rng.integers(0, 4, 200)
    assert spearman(a, b) == pytest.approx(spearmanr(a, b).statistic, abs=1e-12)
