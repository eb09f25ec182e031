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
