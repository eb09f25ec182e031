"""Index tables of a lattice for the planner, built once per lattice.

Pull (value iteration): the distinct (orientation, drow, dcol) maps that Q reads, grouped so
that one soft maximum per group and one over each orientation's successor groups give V
(exact whenever every orientation reaching g uses all of g's maps once; otherwise one group
per map and a soft maximum over the N actions). Push (visitation): the (j, i) pairs that
land in the same (orientation, offset), and, where the lattice allows, a structured form in
which every target orientation receives D offsets whose slot s comes from one orientation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from offroad_data.lattice import Lattice


@dataclass(frozen=True)
class Tables:
    """Index tables of one lattice, built once (see module docstring)."""

    pad: int
    # pull: groups of (orientation, drow, dcol) maps combined by one soft maximum, and for
    # each orientation j the groups it takes the soft maximum over
    pull_groups: tuple[tuple[tuple[int, int, int], ...], ...]
    pull_succ: torch.Tensor  # (M, S) long into pull_groups
    # push, general form: groups of (j, i) pairs landing in the same (orientation, offset)
    push_target: tuple[tuple[int, int, int], ...]  # (orientation, drow, dcol) per group
    push_j: torch.Tensor  # (S2, G) long: source orientation of slot m of group g
    push_flat: torch.Tensor  # (G, S2) long: j * N + i of each slot, or -1 for none
    # push, structured form (None when the lattice lacks it): every target orientation k
    # receives D offsets, and slot s of each comes from the same orientation J[s, k]
    push_src: torch.Tensor | None  # (S, M) long: J
    push_action: torch.Tensor | None  # (S, D, M) long: action of slot s, offset d, or -1
    push_offset: tuple[tuple[tuple[int, int], ...], ...] | None  # [d][k] = (drow, dcol)


_CACHE: dict[tuple, Tables] = {}


def _structured_push(members: dict[tuple, list[tuple[int, int]]], m: int):
    by_k: dict[int, list[tuple]] = {k: [] for k in range(m)}
    for t in sorted(members):
        by_k[t[0]].append(t)
    if len({len(v) for v in by_k.values()}) != 1:
        return None, None, None
    d = len(by_k[0])
    src: list[list[int]] = []

    def order(k: int, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
        return sorted(pairs, key=lambda ji: ((ji[0] - k) % m, ji[1]))  # relative orientation

    for k in range(m):
        lists = [order(k, members[t]) for t in by_k[k]]
        js = [[j for j, _ in lst] for lst in lists]
        if any(x != js[0] for x in js) or len(set(js[0])) != len(js[0]):
            return None, None, None
        src.append(js[0])
    s = max(len(x) for x in src)
    src_t = np.zeros((s, m), np.int64)
    act = np.full((s, d, m), -1, np.int64)
    for k in range(m):
        for dd, t in enumerate(by_k[k]):
            for slot, (j, i) in enumerate(order(k, members[t])):
                src_t[slot, k] = j
                act[slot, dd, k] = i
    offs = tuple(tuple((by_k[k][dd][1], by_k[k][dd][2]) for k in range(m)) for dd in range(d))
    return torch.as_tensor(src_t), torch.as_tensor(act), offs


def lattice_tables(lattice: Lattice) -> Tables:
    """The tables of a lattice (cached by its offsets and next orientations)."""
    key = (lattice.offsets.tobytes(), lattice.offsets.shape, lattice.next_orientation.tobytes())
    if key in _CACHE:
        return _CACHE[key]
    off, nxt = lattice.offsets, lattice.next_orientation
    m, n = nxt.shape

    def unit(j: int, i: int) -> tuple[int, int, int]:
        return int(nxt[j, i]), int(off[j, i, 0]), int(off[j, i, 1])

    units = {unit(j, i) for j in range(m) for i in range(n)}
    by_g: dict[int, set] = {}
    for u in units:
        by_g.setdefault(u[0], set()).add(u)
    # Factor when every orientation that reaches g uses all of g's maps, each once.
    factored = True
    for j in range(m):
        mine = [unit(j, i) for i in range(n)]
        if len(set(mine)) != len(mine):
            factored = False
        for g in {u[0] for u in mine}:
            if {u for u in mine if u[0] == g} != by_g[g]:
                factored = False
    succ = None
    if factored:
        groups = [tuple(sorted(by_g[g])) for g in sorted(by_g)]
        index = {grp[0][0]: k for k, grp in enumerate(groups)}
        succ = [sorted({index[int(nxt[j, i])] for i in range(n)}) for j in range(m)]
        if len({len(x) for x in succ}) != 1:
            succ = None
    if succ is None:  # generic: one soft maximum over the N actions of each orientation
        groups = [(u,) for u in sorted(units)]
        index = {grp[0]: k for k, grp in enumerate(groups)}
        succ = [[index[unit(j, i)] for i in range(n)] for j in range(m)]
    targets = sorted(units)
    members: dict[tuple, list[tuple[int, int]]] = {t: [] for t in targets}
    for j in range(m):
        for i in range(n):
            members[unit(j, i)].append((j, i))
    slots = max(len(v) for v in members.values())
    push_j = np.zeros((slots, len(targets)), np.int64)
    push_flat = np.full((len(targets), slots), -1, np.int64)
    for g, t in enumerate(targets):
        for s, (j, i) in enumerate(members[t]):
            push_j[s, g] = j
            push_flat[g, s] = j * n + i
    src, act, offs = _structured_push(members, m)
    tables = Tables(
        pad=int(np.abs(off).max()) if off.size else 0,
        pull_groups=tuple(groups), pull_succ=torch.as_tensor(succ, dtype=torch.long),
        push_target=tuple(targets), push_j=torch.as_tensor(push_j),
        push_flat=torch.as_tensor(push_flat), push_src=src, push_action=act, push_offset=offs)
    _CACHE[key] = tables
    return tables


def circulant(src: torch.Tensor, m: int) -> list[int] | None:
    """Per slot s the constant c with J[s, k] = k + c (mod M), or None."""
    k = torch.arange(m)
    out = []
    for row in src.cpu():
        c = int(row[0])
        c = c - m if c > m // 2 else c
        if not torch.equal(row, (k + c) % m):
            return None
        out.append(c)
    return out


class RowMajor:
    """A batch of (H, W) maps padded by p cells and laid out row by row, the scenes side by
    side in each row: cell (b, r, c) at (r + p) * b_row + b * (W + 2p) + c + p, b_row = B x
    (W + 2p). A move by (dr, dc) is the fixed offset dr * b_row + dc; the rows r0..r1 of
    every scene are one contiguous run."""

    def __init__(self, b: int, h: int, w: int, p: int) -> None:
        self.b, self.h, self.w, self.p = b, h, w, p
        self.wp = w + 2 * p
        self.row = b * self.wp
        self.size = (h + 2 * p) * self.row
        self.edge = p * self.row + p  # the farthest a move reaches in the run

    def pad(self, x: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        """(..., B, H, W) -> (..., cells), ``fill`` on the padding."""
        lead = x.shape[:-3]
        out = x.new_full((*lead, self.h + 2 * self.p, self.b, self.wp), fill)
        out[..., self.p:self.p + self.h, :, self.p:self.p + self.w] = x.transpose(-3, -2)
        return out.reshape(*lead, self.size)

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        """(..., cells) -> (..., B, H, W)."""
        v = x.reshape(*x.shape[:-1], self.h + 2 * self.p, self.b, self.wp)
        return v[..., self.p:self.p + self.h, :, self.p:self.p + self.w].transpose(-3, -2)

    def index(self, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        bi = torch.arange(self.b, device=rows.device)
        return (rows + self.p) * self.row + bi * self.wp + cols + self.p

    def offset(self, dr: int, dc: int) -> int:
        return int(dr) * self.row + int(dc)

    def inner(self, device) -> torch.Tensor:
        m = torch.zeros(self.h + 2 * self.p, self.b, self.wp, dtype=torch.bool, device=device)
        m[self.p:self.p + self.h, :, self.p:self.p + self.w] = True
        return m.reshape(-1)

    def standard(self, x: torch.Tensor) -> torch.Tensor:
        """(..., cells) -> a view (..., B, H + 2p, W + 2p), padding included."""
        v = x.view(*x.shape[:-1], self.h + 2 * self.p, self.b, self.wp)
        return v.transpose(-3, -2)

    def reach(self, start_rows: torch.Tensor, n_steps: int) -> list[tuple[int, int]]:
        """For each step k = 1..n_steps, [a, e): the run of the rows within k moves of a
        start row (k rounded up to a multiple of 8, so that few runs differ), kept ``edge``
        inside the buffer so that every shifted read stays in it."""
        lo, hi = int(start_rows.min()), int(start_rows.max())
        out = []
        for k in range(1, n_steps + 1):
            k = min(-(-k // 8) * 8, n_steps)  # in blocks of 8 steps: fewer distinct runs
            r0, r1 = max(0, lo - k * self.p), min(self.h, hi + k * self.p + 1)
            out.append((max((r0 + self.p) * self.row, self.edge),
                        min((r1 + self.p) * self.row, self.size - self.edge)))
        return out
