"""Planning on the lattice: soft value iteration (RL ConvNet; its visitation: ``visitation``).

Algorithms 3 and 4 of the paper, batched over scenes, in torch, on whatever device the
reward lives on. States are (orientation, row, col); every array is indexed as
``[b, orientation, (action,) row, col]``. The lattice (``offroad_data.lattice.Lattice``)
gives, for orientation j and action i, the next orientation g(j, i) and the cell offset
(drow, dcol); a move that leaves the grid is not allowed.

The paper's transition kernels are one-hot (the lattice is deterministic), so each
convolution is a shift: value iteration reads V[g(j, i)] at s + offset(j, i) (a pull from the
successor), visitation adds the mass of s into s + offset(j, i) (a push to the successor).
Many (orientation, action) pairs read the same shifted map: on the default lattice action
(steer, direction) from j reads V[j + steer] shifted by direction x dir(j + steer), so there
are 16 distinct shifted maps, not 48, and the soft maximum over the six actions factors into
a soft maximum over the two directions for each successor orientation, then over the three
successors. The factoring is exact and is found from the lattice's tables, so it holds for
any lattice (the holonomic baseline has one orientation and eight shifted maps).

Unreachable values use a large finite sentinel inside the loop (``-inf`` there costs two to
three times more and risks NaN); the results carry ``-inf`` where the sentinel stands.
State visitation (Algorithm 4) is in ``offroad_irl.visitation``; sampling paths from the
policy and the path of highest reward are in ``offroad_irl.latticepaths``.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from offroad_data.lattice import Lattice
from offroad_irl.errors import PlanningError
from offroad_irl.latticeindex import RowMajor, Tables, lattice_tables

MOVE_REWARDS = ("state", "length")
NEG = -1e30  # sentinel for "cannot reach the goal" inside the loops
_UNREACHED = NEG / 2  # anything below this is the sentinel plus rounding
SETTLE_EVERY = 4  # iterations between the checks of whether V has stopped changing


class _Settle:
    """Whether value iteration may stop: every ``SETTLE_EVERY`` iterations the values before
    one iteration are kept and compared with those after it. ``ran``: iterations run."""

    def __init__(self, tolerance: float | None, n_iter: int) -> None:
        self.tolerance = None if tolerance is None or tolerance < 0 else tolerance
        self.n_iter = self.ran = n_iter
        self._prev: torch.Tensor | None = None

    def before(self, it: int, v: torch.Tensor) -> bool:
        """Keep V before iteration ``it`` if this iteration is checked; True if it is."""
        if self.tolerance is None or it % SETTLE_EVERY != SETTLE_EVERY - 1 or \
                it == self.n_iter - 1:
            return False
        if self._prev is None:
            self._prev = torch.empty_like(v)
        self._prev.copy_(v)
        return True

    def after(self, it: int, v: torch.Tensor) -> bool:
        """After a checked iteration ``it``: True (and ``ran`` set) if V moved no more than the
        tolerance (at 0: not at all)."""
        assert self._prev is not None
        if self.tolerance == 0:
            settled = torch.equal(self._prev, v)
        else:
            same = v == self._prev  # -inf (a cell of -inf reward) or the sentinel in both
            moved = torch.where(same, 0.0, (v - self._prev).abs())
            settled = bool(moved.max() <= self.tolerance)
        if settled:
            self.ran = it + 1
        return settled


def check_cells(name: str, cells: torch.Tensor, shape: tuple[int, int], batch: int,
                 width: int, scene_ids: list[str] | None) -> None:
    if cells.shape != (batch, width):
        raise PlanningError(f"{name} must be ({batch}, {width}), got {tuple(cells.shape)}")
    bad = ((cells[:, 0] < 0) | (cells[:, 0] >= shape[0]) | (cells[:, 1] < 0)
           | (cells[:, 1] >= shape[1]))
    if bad.any():
        b = int(torch.nonzero(bad)[0, 0])
        raise PlanningError(f"{scene_name(b, scene_ids)}: {name} {cells[b].tolist()} lies outside "
                            f"the {shape[0]} x {shape[1]} grid")


def scene_name(b: int, scene_ids: list[str] | None) -> str:
    return f"scene {scene_ids[b]!r}" if scene_ids else f"scene {b} of the batch"


def _shifted(vp: torch.Tensor, g: int, dr: int, dc: int, pad: int, h: int, w: int
             ) -> torch.Tensor:
    """vp[:, g] read at s + (dr, dc) for every cell s (a view of the padded map)."""
    return vp[:, g, pad + dr:pad + dr + h, pad + dc:pad + dc + w]


def _soft_max(maps: list[torch.Tensor]) -> torch.Tensor:
    if len(maps) == 1:
        return maps[0]
    if len(maps) == 2:
        return torch.logaddexp(maps[0], maps[1])
    return torch.logsumexp(torch.stack(maps, 1), dim=1)


def move_lengths(lattice: Lattice) -> np.ndarray:
    """(M, N) the length of each move in cells (1 straight, 1.41 diagonal)."""
    off = np.asarray(lattice.offsets, float)
    return np.hypot(off[..., 0], off[..., 1])


def length_rewards(reward: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """(B, M, N, H, W): what ``move_reward = "length"`` adds to R(s) for move (j, i) from s,
    (length(j, i) - 1) R(s), so that a move earns R(s) per cell of its length. Refused for a
    lattice whose moves sweep cells (their swept cells already pay for the length)."""
    if lattice.sweeps:
        raise PlanningError(f"move_reward 'length' needs a lattice whose moves do not sweep "
                            f"cells; {lattice.name!r} sweeps them (each swept cell already "
                            "pays its reward)")
    ell = torch.as_tensor(move_lengths(lattice) - 1.0, dtype=reward.dtype, device=reward.device)
    ell = ell[None, :, :, None, None]
    # a straight move adds nothing, also where R(s) = -inf (0 x -inf would be NaN)
    return torch.where(ell == 0, 0.0, ell * reward[:, None, None])


def expected_move_length(log_policy: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """(B, M, H, W): the policy's expected length (cells) of the move it makes from each
    state; 0 where no action is allowed."""
    ell = torch.as_tensor(move_lengths(lattice), dtype=log_policy.dtype,
                          device=log_policy.device)
    return (torch.exp(log_policy) * ell[None, :, :, None, None]).sum(2)


def soft_value_iteration(reward: torch.Tensor, goal: torch.Tensor, lattice: Lattice, *,
                         n_iter: int = 150, discount: float = 1.0,
                         move_reward: str = "state", tolerance: float | None = 0.0,
                         stats: dict | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Algorithm 3 (RL ConvNet): soft value iteration with an absorbing goal.

    ``reward`` (B, H, W) is R(s) of the current cell, ``goal`` (B, 2) long (row, col). Each of
    the ``n_iter`` iterations sets V(goal) = 0 for every orientation, then
    Q[b, j, i, s] = R[b, s] + discount * V[b, g(j, i), s + offset(j, i)] and
    V[b, j] = logsumexp_i Q[b, j, i]. With ``move_reward = "length"`` a move earns R[b, s]
    times its length in cells instead (a diagonal move 1.41 R), as a cost per metre does:
    then a zig-zag of diagonal moves no longer costs what a straight line of the same number
    of steps costs. Returns V (B, M, H, W), Q and log_policy = Q - V
    (B, M, N, H, W). Moves leaving the grid or into states that cannot reach the goal within
    ``n_iter`` steps have Q = -inf (probability 0); states that cannot reach it at all have
    V = -inf and log_policy = -inf for every action. Differentiable in ``reward`` when it
    requires grad (a slower path that keeps every iteration); otherwise in place.

    ``tolerance``: the in-place paths stop before ``n_iter`` (the cap, the paper's K) once
    an iteration changes no value by more than this (checked every ``SETTLE_EVERY``
    iterations). At 0, the default, they stop once an iteration leaves V unchanged bit for
    bit: an iteration is a fixed function of V, so every later one would leave it unchanged
    too, and the results are those of all ``n_iter`` iterations exactly. On the study's
    scenes that is after 108-124 of 150 with a trained model, 139 on average in its
    trainings (docs/results/ablations/vi_convergence); costs cheaper than log(moves a
    state has) never settle. ``None`` or negative: always ``n_iter``. ``stats``, where
    given, receives ``iterations``: how many ran.
    """
    if reward.ndim != 3:
        raise PlanningError(f"reward must be (B, H, W), got {tuple(reward.shape)}")
    if not 0.5 < discount <= 1.0:  # at 0.5 or less the discounted sentinel looks reachable
        raise PlanningError(f"discount must be in (0.5, 1], got {discount}")
    if n_iter < 1:
        raise PlanningError(f"n_iter must be at least 1, got {n_iter}")
    if tolerance is not None and not np.isfinite(tolerance):
        raise PlanningError(f"tolerance must be None or finite, got {tolerance}")
    b, h, w = reward.shape
    goal = torch.as_tensor(goal, dtype=torch.long, device=reward.device)
    check_cells("goal", goal, (h, w), b, 2, None)
    if move_reward not in MOVE_REWARDS:
        raise PlanningError(f"move_reward must be one of {', '.join(MOVE_REWARDS)}, got "
                            f"{move_reward!r}")
    t = lattice_tables(lattice)
    swr = swept_rewards(reward, lattice) if lattice.sweeps else None
    grad = reward.requires_grad and torch.is_grad_enabled()
    by_group = None
    if move_reward == "length":  # per-move rewards: the swept code paths take any
        swr = length_rewards(reward, lattice)
        by_group = None if grad else _group_lengths(t)
    settle = _Settle(tolerance, n_iter)
    if not grad and _is_grid8(lattice):
        with torch.no_grad():
            v, vp = _value_iteration_grid8(reward, goal, n_iter, discount,
                                           length=move_reward == "length", settle=settle)
    elif by_group is not None:  # each group of shifted maps has one move length: factored
        with torch.no_grad():
            v, vp = _value_iteration_inplace(reward, goal, t, lattice.n_orientations, n_iter,
                                             discount, group_lengths=by_group, settle=settle)
    elif swr is not None and grad:
        v, vp = _value_iteration_swept(reward, swr, goal, lattice, t.pad, n_iter, discount)
    elif swr is not None:
        with torch.no_grad():
            v, vp = _value_iteration_swept_inplace(reward, swr, goal, lattice, t.pad, n_iter,
                                                   discount, settle=settle)
    elif reward.requires_grad and torch.is_grad_enabled():
        v, vp = _value_iteration_autograd(reward, goal, t, lattice.n_orientations, n_iter,
                                          discount)
    else:
        with torch.no_grad():
            v, vp = _value_iteration_inplace(reward, goal, t, lattice.n_orientations, n_iter,
                                             discount, settle=settle)
    if stats is not None:
        stats["iterations"] = settle.ran
    p = t.pad
    nxt, off = lattice.next_orientation, lattice.offsets
    # indexed as q[b, j, i, row, col]
    q = torch.stack([torch.stack([_shifted(vp, int(nxt[j, i]), int(off[j, i, 0]),
                                           int(off[j, i, 1]), p, h, w)
                                  for i in range(lattice.n_actions)], 1)
                     for j in range(lattice.n_orientations)], 1) + reward[:, None, None]
    if swr is not None:
        q = q + swr
    q_dead = q < _UNREACHED
    v_dead = v < _UNREACHED
    ninf = torch.tensor(float("-inf"), dtype=reward.dtype, device=reward.device)
    q = torch.where(q_dead, ninf, q)
    log_policy = torch.where(q_dead | v_dead.unsqueeze(2), ninf, q - v.unsqueeze(2))
    v = torch.where(v_dead, ninf, v)
    return v, q, log_policy


def _values_read(v: torch.Tensor, bi: torch.Tensor, goal: torch.Tensor, pad: int,
                 discount: float) -> torch.Tensor:
    """The values an iteration reads, out of place: V padded with the sentinel, 0 at the
    goal for every orientation, discounted."""
    vp = F.pad(v, (pad, pad, pad, pad), value=NEG)
    vp[bi, :, goal[:, 0] + pad, goal[:, 1] + pad] = 0.0
    return vp * discount if discount != 1.0 else vp


def swept_reach(lattice: Lattice) -> int:
    """The farthest any swept cell lies from its move's start, in rows or columns."""
    return max([abs(x) for row in lattice.swept for cells in row for c in cells for x in c],
               default=0)


def swept_rewards(reward: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """(B, M, N, H, W): the reward of the cells each move sweeps between its start and its
    end, summed; the sentinel where one of them lies outside the grid (no such move)."""
    b, h, w = reward.shape
    m, n = lattice.next_orientation.shape
    p = swept_reach(lattice)
    rp = F.pad(reward, (p, p, p, p), value=NEG)
    out = []
    for j in range(m):
        row = []
        for i in range(n):
            acc = reward.new_zeros(b, h, w)
            for dr, dc in lattice.swept[j][i]:
                acc = acc + rp[:, p + dr:p + dr + h, p + dc:p + dc + w]
            row.append(acc.clamp(min=NEG))
        out.append(torch.stack(row, 1))
    return torch.stack(out, 1)


def _value_iteration_swept(reward, swr, goal, lattice: Lattice, pad: int, n_iter: int,
                           discount: float):
    """Value iteration for a lattice whose moves sweep cells: Q of move (j, i) adds the swept
    cells' reward ``swr[:, j, i]`` to R(s) and the successor's value; out of place (autograd
    follows it when the reward requires grad)."""
    b, h, w = reward.shape
    m, n = lattice.next_orientation.shape
    nxt, off = lattice.next_orientation, lattice.offsets
    bi = torch.arange(b, device=reward.device)
    v = torch.full((b, m, h, w), NEG, dtype=reward.dtype, device=reward.device)
    r = reward.unsqueeze(1)
    for _ in range(n_iter):
        vp = _values_read(v, bi, goal, pad, discount)
        rows = [torch.logsumexp(torch.stack(
            [_shifted(vp, int(nxt[j, i]), int(off[j, i, 0]), int(off[j, i, 1]), pad, h, w)
             + swr[:, j, i] for i in range(n)], 1), dim=1) for j in range(m)]
        v = r + torch.stack(rows, 1)
        v = v.masked_fill(v < _UNREACHED, NEG)
    return v, vp


def _value_iteration_swept_inplace(reward, swr, goal, lattice: Lattice, pad: int, n_iter: int,
                                   discount: float, settle: _Settle | None = None):
    """``_value_iteration_swept`` in preallocated buffers (no autograd): per iteration the
    M x N successor maps are copied side by side, the swept rewards added in one go, and one
    logsumexp over the actions gives V."""
    b, h, w = reward.shape
    m, n = lattice.next_orientation.shape
    nxt, off = lattice.next_orientation, lattice.offsets
    dev, dt = reward.device, reward.dtype
    bi = torch.arange(b, device=dev)
    gr, gc = goal[:, 0] + pad, goal[:, 1] + pad
    vp = torch.full((b, m, h + 2 * pad, w + 2 * pad), NEG, dtype=dt, device=dev)
    vint = vp[:, :, pad:pad + h, pad:pad + w]
    src = vp if discount == 1.0 else torch.empty_like(vp)
    q = torch.empty((b, n, m, h, w), dtype=dt, device=dev)  # action-major: q[:, i] is whole
    swr_t = swr.transpose(1, 2).contiguous()
    reads = [(j, i, int(nxt[j, i]), int(off[j, i, 0]), int(off[j, i, 1]))
             for j in range(m) for i in range(n)]
    r = reward.unsqueeze(1)
    settle = settle or _Settle(None, n_iter)
    for it in range(n_iter):
        checked = settle.before(it, vint)
        vp[bi, :, gr, gc] = 0.0
        if discount != 1.0:
            torch.mul(vp, discount, out=src)
        for j, i, g, dr, dc in reads:
            q[:, i, j].copy_(_shifted(src, g, dr, dc, pad, h, w))
        q += swr_t
        if it == n_iter - 1:
            src = src.clone()  # the maps Q reads, before V is overwritten
        if n == 1:
            vint.copy_(q[:, 0])
        else:
            torch.logaddexp(q[:, 0], q[:, 1], out=vint)
            for i in range(2, n):
                torch.logaddexp(vint, q[:, i], out=vint)
        vint += r
        vint.masked_fill_(vint < _UNREACHED, NEG)
        if checked and settle.after(it, vint):
            out = vint.clone()
            vp[bi, :, gr, gc] = 0.0
            return out, (vp.clone() if discount == 1.0 else torch.mul(vp, discount))
    return vint.clone(), src


def _value_iteration_autograd(reward, goal, t: Tables, m: int, n_iter: int, discount: float):
    """Out-of-place iterations (autograd keeps them); returns V and the last padded V read."""
    b, h, w = reward.shape
    p = t.pad
    bi = torch.arange(b, device=reward.device)
    succ = t.pull_succ.to(reward.device)
    v = torch.full((b, m, h, w), NEG, dtype=reward.dtype, device=reward.device)
    r = reward.unsqueeze(1)
    for _ in range(n_iter):
        vp = _values_read(v, bi, goal, p, discount)
        parts = [_soft_max([_shifted(vp, g, dr, dc, p, h, w) for g, dr, dc in grp])
                 for grp in t.pull_groups]
        stacked = torch.stack(parts, 1)  # indexed as [b, group, row, col]
        if succ.shape[1] == 1:
            v = r + stacked[:, succ[:, 0]]
        else:
            v = r + torch.logsumexp(stacked[:, succ], dim=2)
        if discount != 1.0:  # discounting lifts the sentinel; put it back
            v = v.masked_fill(v < _UNREACHED, NEG)
    return v, vp


def _group_lengths(t: Tables) -> list[float] | None:
    """The move length of each group of shifted maps (the maps a soft maximum combines),
    or None where a group holds moves of different lengths."""
    out = []
    for grp in t.pull_groups:
        lengths = {round(float(np.hypot(dr, dc)), 12) for _, dr, dc in grp}
        if len(lengths) != 1:
            return None
        out.append(lengths.pop())
    return out


def _circulant_successors(t: Tables, m: int) -> list[int] | None:
    """The shifts c with orientation j's successor groups = {j + c (mod M)}, when the groups
    are one per orientation (group k holds orientation k's maps) and every orientation has
    the same shifts (the paper's lattice: -1, 0, +1); None otherwise."""
    if len(t.pull_groups) != m or any(grp[0][0] != k for k, grp in enumerate(t.pull_groups)):
        return None
    succ = t.pull_succ.tolist()
    shifts = sorted({(x + m // 2) % m - m // 2 for x in succ[0]})  # signed, from j = 0
    for j, row in enumerate(succ):
        if sorted(row) != sorted((j + c) % m for c in shifts) or len(set(row)) != len(row):
            return None
    return shifts


def _value_iteration_inplace(reward, goal, t: Tables, m: int, n_iter: int, discount: float,
                             group_lengths: list[float] | None = None,
                             settle: _Settle | None = None):
    """The same iterations in preallocated buffers (no autograd): a pairwise logaddexp per
    group of shifted maps, then over each orientation's successor groups. With
    ``group_lengths`` (move_reward "length") each group adds length x R(s) before the
    successor groups are combined, instead of R(s) after.

    Where the successor groups are circulant (``_circulant_successors``) the groups live in
    a buffer with q wrapped orientations on either side, so each successor shift is a view
    of it and one logaddexp over all M orientations combines it: no gathers, no temporaries;
    and iteration k computes only the rows within k moves of a goal's row (the rest cannot
    reach a goal yet: on the study's windows, goals on the far edge, that skips about a
    third of the work and changes no value). The sentinel needs no resetting at discount 1:
    NEG plus any finite reward of a cost map rounds back to NEG (its float32 spacing is
    7.6e22), and logaddexp of two NEG is NEG.
    """
    b, h, w = reward.shape
    p = t.pad
    dev, dt = reward.device, reward.dtype
    bi = torch.arange(b, device=dev)
    gr, gc = goal[:, 0] + p, goal[:, 1] + p
    vp = torch.full((b, m, h + 2 * p, w + 2 * p), NEG, dtype=dt, device=dev)
    vint = vp[:, :, p:p + h, p:p + w]
    src = vp if discount == 1.0 else torch.empty_like(vp)
    shifts = _circulant_successors(t, m)
    q = max(abs(c) for c in shifts) if shifts else 0
    n_groups = len(t.pull_groups)
    parts_w = torch.empty((b, n_groups + 2 * q, h, w), dtype=dt, device=dev)
    parts = parts_w[:, q:q + n_groups]
    if not shifts:
        succ = t.pull_succ.to(dev)
        acc = torch.empty((b, m, h, w), dtype=dt, device=dev)
    r = reward.unsqueeze(1)
    r_group = None
    if group_lengths is not None:
        ell = torch.as_tensor(group_lengths, dtype=dt, device=dev)
        r_group = reward.unsqueeze(1) * ell[None, :, None, None]  # (B, groups, H, W)
    g_lo, g_hi = (int(x) for x in (goal[:, 0].min(), goal[:, 0].max())) if b else (0, 0)

    def views(r0: int, r1: int):  # the operands of one iteration over rows [r0, r1)
        groups = [(parts[:, k, r0:r1],
                   [vp_read[:, g, p + dr + r0:p + dr + r1, p + dc:p + dc + w]
                    for g, dr, dc in grp]) for k, grp in enumerate(t.pull_groups)]
        wraps = ([(parts_w[:, :q, r0:r1], parts_w[:, n_groups:n_groups + q, r0:r1]),
                  (parts_w[:, n_groups + q:, r0:r1], parts_w[:, q:2 * q, r0:r1])]
                 if shifts and q else [])
        succ_views = ([parts_w[:, q + c:q + c + m, r0:r1] for c in shifts] if shifts else [])
        return (groups, wraps, succ_views, vint[:, :, r0:r1], r[:, :, r0:r1],
                None if r_group is None else (parts[:, :, r0:r1], r_group[:, :, r0:r1]))

    vp_read = src
    settle = settle or _Settle(None, n_iter)
    cache: dict[tuple[int, int], tuple] = {}
    for it in range(n_iter):
        # rows that can reach a goal within it + 1 moves (rounded up to blocks of 8, so
        # that few row ranges differ); every other row holds NEG, what the iteration would
        # write there too (NEG plus rewards and log 2 rounds to NEG)
        k = min(-(-(it + 1) // 8) * 8, n_iter) * p
        key = (max(0, g_lo - k), min(h, g_hi + k + 1)) if shifts else (0, h)
        if key not in cache:
            cache[key] = views(*key)
        groups, wraps, succ_views, vi, ri, lengths = cache[key]
        checked = settle.before(it, vint)
        vp[bi, :, gr, gc] = 0.0
        if discount != 1.0:
            torch.mul(vp, discount, out=src)
        for out, maps in groups:
            _soft_max_into(out, maps)
        if lengths is not None:
            lengths[0].add_(lengths[1])
        if it == n_iter - 1:
            src = src.clone()  # the maps Q reads, before V is overwritten
        if shifts:
            for dst, from_ in wraps:
                dst.copy_(from_)
            _soft_max_into(vi, succ_views)
        else:
            torch.index_select(parts, 1, succ[:, 0], out=acc)
            for s in range(1, succ.shape[1]):
                torch.logaddexp(acc, parts.index_select(1, succ[:, s]), out=acc)
            vi.copy_(acc)
        if r_group is None:
            vi += ri
        if discount != 1.0:  # discounting lifts the sentinel; put it back
            vi.masked_fill_(vi < _UNREACHED, NEG)
        if checked and settle.after(it, vint):
            # a fixed point: V and the maps Q reads are those of the last iteration
            out = vint.clone()
            vp[bi, :, gr, gc] = 0.0
            return out, (vp.clone() if discount == 1.0 else torch.mul(vp, discount))
    return vint.clone(), src


def _soft_max_into(out: torch.Tensor, maps: list[torch.Tensor]) -> None:
    """out = logsumexp of ``maps``, pairwise, in place."""
    if len(maps) == 1:
        out.copy_(maps[0])
        return
    torch.logaddexp(maps[0], maps[1], out=out)
    for extra in maps[2:]:
        torch.logaddexp(out, extra, out=out)


def _is_grid8(lattice: Lattice) -> bool:
    """One orientation and the eight neighbour moves (the holonomic baseline's grid)."""
    m, n = lattice.next_orientation.shape
    eight = {(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)} - {(0, 0)}
    return (m == 1 and n == 8 and not lattice.sweeps
            and {tuple(int(x) for x in o) for o in lattice.offsets[0]} == eight)


def _value_iteration_grid8(reward, goal, n_iter: int, discount: float, length: bool,
                           settle: _Settle | None = None):
    """In-place iterations for the 8-neighbour grid, its soft maximum over the 3 x 3
    neighbourhood taken separably: a logaddexp of the left and right neighbours of every
    cell, a second of that above and below (the diagonals), one of the cells above and
    below, and its logaddexp with the row's pair (the straight moves): five logaddexp a cell
    instead of seven. With ``length`` the diagonals earn sqrt(2) R(s): V = R(s) +
    logaddexp(straight, diagonal + (sqrt(2) - 1) R(s)).

    The maps are laid out row by row, the scenes side by side (``latticeindex.RowMajor``), so a
    neighbour is a fixed offset and every operation one contiguous run of whole padded rows,
    border cells included: R is padded with the sentinel, so a border cell's V stays at or
    below NEG whatever its neighbours hold. Iteration k computes only the rows within k + 1
    rows of a goal (rounded up to blocks of 8 iterations; the others hold NEG, as the
    iteration would leave them). The sentinel needs no resetting at discount 1: NEG plus a
    finite reward rounds back to NEG (its float32 spacing is 7.6e22)."""
    b, h, w = reward.shape
    lay = RowMajor(b, h, w, 1)
    row = lay.row
    r = lay.pad(reward, NEG)
    vf = torch.full((lay.size,), NEG, dtype=reward.dtype, device=reward.device)
    sf = vf if discount == 1.0 else torch.empty_like(vf)
    pair = torch.full_like(vf, NEG)  # pair[x]: the soft maximum of x's left and right
    diag, straight = torch.empty_like(vf), torch.empty_like(vf)
    extra = (float(np.sqrt(2.0)) - 1.0) * r if length else None
    goal_at = lay.index(goal[:, 0], goal[:, 1])
    g_lo, g_hi = (int(x) for x in (goal[:, 0].min(), goal[:, 0].max())) if b else (0, 0)
    settle = settle or _Settle(None, n_iter)
    cache: dict[tuple[int, int], tuple] = {}
    for it in range(n_iter):
        k = min(-(-(it + 1) // 8) * 8, n_iter)
        a, e = (max(0, g_lo - k) + 1) * row, (min(h, g_hi + k + 1) + 1) * row  # rows [a, e)
        if (a, e) not in cache:
            n = e - a
            cache[a, e] = ((sf[a - row:e + row - 2], sf[a - row + 2:e + row],
                            pair[a - row + 1:e + row - 1]),
                           (pair[a - row:e - row], pair[a + row:e + row], diag[:n]),
                           (sf[a - row:e - row], sf[a + row:e + row], straight[:n]),
                           pair[a:e], vf[a:e], r[a:e], None if extra is None else extra[a:e])
        lr, ud, vert, mid, out, ri, ei = cache[a, e]
        checked = settle.before(it, vf)
        vf.index_fill_(0, goal_at, 0.0)
        if discount != 1.0:
            torch.mul(vf, discount, out=sf)
        torch.logaddexp(*lr[:2], out=lr[2])
        torch.logaddexp(*ud[:2], out=ud[2])
        torch.logaddexp(*vert[:2], out=vert[2])
        torch.logaddexp(vert[2], mid, out=vert[2])
        if ei is not None:
            ud[2].add_(ei)
        if it == n_iter - 1:
            sf = sf.clone()  # the maps Q reads, before V is overwritten
        torch.logaddexp(vert[2], ud[2], out=out)
        out += ri
        if discount != 1.0:  # discounting lifts the sentinel; put it back
            out.masked_fill_(out < _UNREACHED, NEG)
        if checked and settle.after(it, vf):
            v = lay.unpad(vf).unsqueeze(1).clone()
            vf.index_fill_(0, goal_at, 0.0)
            sf = vf.clone() if discount == 1.0 else torch.mul(vf, discount)
            return v, lay.standard(sf).unsqueeze(1)
    return lay.unpad(vf).unsqueeze(1).clone(), lay.standard(sf).unsqueeze(1)


def check_reachable(v: torch.Tensor, start: torch.Tensor, *,
                    scene_ids: list[str] | None = None) -> None:
    """Raise naming the first scene whose start state has no path to its goal."""
    start = torch.as_tensor(start, dtype=torch.long, device=v.device)
    b, _, h, w = v.shape
    check_cells("start", start, (h, w), b, 3, scene_ids)
    val = v[torch.arange(b, device=v.device), start[:, 2], start[:, 0], start[:, 1]]
    dead = ~torch.isfinite(val)
    if dead.any():
        k = int(torch.nonzero(dead)[0, 0])
        raise PlanningError(
            f"{scene_name(k, scene_ids)}: the start state {start[k].tolist()} cannot reach the goal "
            "within the value iteration's steps (walled off, or a path longer than n_iter; "
            "raise the iterations)")
