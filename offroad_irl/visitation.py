"""State visitation (Algorithm 4 of the paper, Svf ConvNet): the expected visits of each
state when the policy of ``planning.soft_value_iteration`` is followed from the start state
for T steps, batched over scenes in torch.

Each step pushes the mass of every state to its successors (a shift a move, as in
``planning``'s docstring); mass that reaches the goal is counted on arrival and goes no
further. Two pushes give the same figures: a structured one for lattices whose sources wrap
round the orientations (the paper's; fewer, larger operations) and a general one for any
lattice; a lattice whose moves sweep cells (the turning lattice) adds the visits of the
cells a move crosses.
"""

from __future__ import annotations

import torch

from offroad_data.lattice import Lattice
from offroad_irl.errors import PlanningError
from offroad_irl.latticeindex import RowMajor, Tables, circulant, lattice_tables
from offroad_irl.planning import check_cells, scene_name, swept_reach


def state_visitation(log_policy: torch.Tensor, start: torch.Tensor, goal: torch.Tensor,
                     lattice: Lattice, *, n_steps: int = 120, per_orientation: bool = False,
                     scene_ids: list[str] | None = None) -> torch.Tensor:
    """Algorithm 4 (Svf ConvNet): expected visits of each state over T = n_steps transitions.

    Layer 0 is the start state (B, 3) long (row, col, orientation); each layer pushes the
    previous one through the policy to the successor cells; mass that reaches the goal
    (B, 2) is counted on arrival and goes no further. Returns the sum of layers 0..T,
    (B, H, W), or (B, M, H, W) with ``per_orientation``. A start whose every action has
    probability 0 (it cannot reach the goal) is an error naming the scene.
    """
    b, m, n, h, w = log_policy.shape
    if (m, n) != tuple(lattice.next_orientation.shape):
        raise PlanningError(f"log_policy has {m} orientations x {n} actions; the lattice "
                            f"{lattice.name!r} has {lattice.next_orientation.shape}")
    dev = log_policy.device
    start = torch.as_tensor(start, dtype=torch.long, device=dev)
    goal = torch.as_tensor(goal, dtype=torch.long, device=dev)
    check_cells("start", start, (h, w), b, 3, scene_ids)
    check_cells("goal", goal, (h, w), b, 2, scene_ids)
    bi = torch.arange(b, device=dev)
    at_goal = (start[:, 0] == goal[:, 0]) & (start[:, 1] == goal[:, 1])
    lp0 = log_policy[bi, start[:, 2], :, start[:, 0], start[:, 1]]
    dead = ~torch.isfinite(lp0).any(1) & ~at_goal
    if dead.any():
        k = int(torch.nonzero(dead)[0, 0])
        raise PlanningError(f"{scene_name(k, scene_ids)}: the start state {start[k].tolist()} "
                            "cannot reach the goal (no action has a path to it)")
    t = lattice_tables(lattice)
    # the structured push needs sources that wrap round the orientations; the general
    # push is correct for any lattice, so every other lattice takes it
    with torch.no_grad():
        if lattice.sweeps:
            total, last = _visitation_general(log_policy, start, goal, t, n_steps)
            total = total + _swept_visits(log_policy, total - last, goal, lattice)
        elif m == 1:
            total = _visitation_one_orientation(log_policy, start, goal, lattice, n_steps)
        elif t.push_src is not None and circulant(t.push_src, m) is not None:
            total = _visitation_structured(log_policy, start, goal, t, n_steps)
        else:
            total = _visitation_general(log_policy, start, goal, t, n_steps)[0]
    return total if per_orientation else total.sum(1)


def _swept_visits(log_policy, pushed, goal, lattice: Lattice) -> torch.Tensor:
    """Visits of the cells that moves sweep: the mass pushed out of each state over all steps
    (``pushed``, (B, M, H, W), before the goal absorbs it) times each move's probability,
    added at every cell the move sweeps; under the orientation the move starts from."""
    b, m, n, h, w = log_policy.shape
    bi = torch.arange(b, device=log_policy.device)
    pushed = pushed.clone()
    pushed[bi, :, goal[:, 0], goal[:, 1]] = 0.0
    p = swept_reach(lattice)
    out = log_policy.new_zeros(b, m, h + 2 * p, w + 2 * p)
    pol = torch.exp(log_policy)
    for j in range(m):
        for i in range(n):
            if not lattice.swept[j][i]:
                continue
            flow = pushed[:, j] * pol[:, j, i]
            for dr, dc in lattice.swept[j][i]:
                out[:, j, p + dr:p + dr + h, p + dc:p + dc + w] += flow
    return out[:, :, p:p + h, p:p + w]


def _visitation_structured(log_policy, start, goal, t: Tables, n_steps: int) -> torch.Tensor:
    """Each target orientation k takes D shifted maps, slot s of each from orientation
    J[s, k] = k + c[s] (mod M; a lattice whose ``circulant`` is not None): per step one
    multiply-add per (slot, offset, orientation, cell), then D x M shifted reads.

    Maps are padded by the lattice's reach and laid out row by row, the batch's scenes side
    by side in each row (``latticeindex.RowMajor``): a shift is then a fixed offset and every
    operation one contiguous 1-D run, and step k covers only the rows k + 1 moves can
    reach from a start (elsewhere the mass is 0, as the step would leave it). The policy is
    0 on the padding and out of the goal (absorbed: counted on arrival, not pushed on), so
    what lands on the padding is never pushed on."""
    b, m, n, h, w = log_policy.shape
    lay = RowMajor(b, h, w, max(t.pad, 1))
    dev = log_policy.device
    bi = torch.arange(b, device=dev)
    src = t.push_src.to(dev)  # (S, M)
    act = t.push_action.to(dev)  # (S, D, M)
    n_slots, n_off = act.shape[:2]
    # pol[s, d, k] = pi[J[s, k], action(s, d, k)], 0 for an empty slot
    pol = torch.exp(log_policy)
    pol = torch.cat([pol, pol.new_zeros(b, m, 1, h, w)], 2)
    pol[bi, :, :, goal[:, 0], goal[:, 1]] = 0.0
    jj = src[:, None, :].expand(n_slots, n_off, m)
    ii = torch.where(act < 0, n, act)
    pol = lay.pad(pol[:, jj, ii].permute(1, 2, 3, 0, 4, 5))  # (S, D, M, cells)
    shift = circulant(src, m)
    # Orientation wraps around: d lives in two ping-pong buffers padded by q orientations
    # on each side (copies of the far end), so slot s reads orientation k + shift[s] as a
    # view. The pushed mass is gathered: D'[k](s) = sum_d A[d, k](s - offset(d, k)).
    q = max(abs(x) for x in shift)
    bufs = [log_policy.new_zeros(m + 2 * q, lay.size) for _ in range(2)]
    bufs[0][q + start[:, 2], lay.index(start[:, 0], start[:, 1])] = 1.0
    total = bufs[0][q:q + m].clone()
    acc = log_policy.new_zeros(n_off, m, lay.size)
    offs = [[lay.offset(*t.push_offset[dd][k]) for dd in range(n_off)] for k in range(m)]
    def views(a: int, e: int, par: int):  # the operands of one step over cells [a, e)
        cur, nxt = bufs[par], bufs[1 - par]
        ra, re = max(a - lay.edge, 0), min(e + lay.edge, lay.size)  # the products read
        wraps = ([(cur[:q, ra:re], cur[m:m + q, ra:re]),
                  (cur[m + q:, ra:re], cur[q:2 * q, ra:re])] if q else [])
        prods = [(pol[s, ..., ra:re], cur[q + shift[s]:q + shift[s] + m, ra:re])
                 for s in range(n_slots)]
        gathers = [(nxt[q + k, a:e], [acc[dd, k, a - sh:e - sh] for dd, sh in enumerate(offs[k])])
                   for k in range(m)]
        return wraps, acc[..., ra:re], prods, gathers, total[:, a:e], nxt[q:q + m, a:e]

    cache: dict[tuple[int, int, int], tuple] = {}
    for it, (a, e) in enumerate(lay.reach(start[:, 0], n_steps)):  # nxt's cells
        key = (a, e, it % 2)
        if key not in cache:
            cache[key] = views(*key)
        wraps, prod, prods, gathers, tot, new = cache[key]
        for dst, src_ in wraps:
            dst.copy_(src_)
        torch.mul(*prods[0], out=prod)
        for x, y in prods[1:]:
            prod.addcmul_(x, y)
        for out, reads in gathers:
            if len(reads) == 1:
                out.copy_(reads[0])
            else:
                torch.add(reads[0], reads[1], out=out)
                for extra in reads[2:]:
                    out += extra
        tot += new
    return lay.unpad(total).permute(1, 0, 2, 3)


def _visitation_general(log_policy, start, goal, t: Tables, n_steps: int
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Any lattice: the policy regrouped by landing (orientation, offset). Returns the sum
    of the layers and the last layer."""
    b, m, n, h, w = log_policy.shape
    p = t.pad
    dev = log_policy.device
    bi = torch.arange(b, device=dev)
    flat = torch.exp(log_policy).reshape(b, m * n, h, w)
    flat = torch.cat([flat, flat.new_zeros(b, 1, h, w)], 1)
    idx = t.push_flat.to(dev)
    idx = torch.where(idx < 0, m * n, idx)
    pol = flat[:, idx.T]  # indexed as [b, slot, group, row, col]
    push_j = t.push_j.to(dev)
    d = log_policy.new_zeros(b, m, h, w)
    d[bi, start[:, 2], start[:, 0], start[:, 1]] = 1.0
    total = d.clone()
    out = log_policy.new_zeros(b, m, h + 2 * p, w + 2 * p)
    for _ in range(n_steps):
        d[bi, :, goal[:, 0], goal[:, 1]] = 0.0
        acc = torch.mul(d[:, push_j[0]], pol[:, 0])  # indexed as [b, group, row, col]
        for s in range(1, push_j.shape[0]):
            acc.addcmul_(d[:, push_j[s]], pol[:, s])
        out.zero_()
        for g, (k, dr, dc) in enumerate(t.push_target):
            out[:, k, p + dr:p + dr + h, p + dc:p + dc + w] += acc[:, g]
        d = out[:, :, p:p + h, p:p + w].clone()
        total += d
    return total, d


def _visitation_one_orientation(log_policy, start, goal, lattice: Lattice, n_steps: int
                                ) -> torch.Tensor:
    """One orientation (the grid): each move's probability is shifted once, before the
    steps, onto the cell the move lands on, P_i(s) = pi(s - offset_i, i), with 0 for moves
    out of the goal (absorbed: counted on arrival, not pushed on). Each step is then one
    multiply-add a move over one contiguous 1-D run (``latticeindex.RowMajor``), d'(s) = sum_i P_i(s)
    d(s - offset_i), over the rows k + 1 moves reach from a start; P is 0 on the padding,
    so what lands there is never pushed on."""
    b, m, n, h, w = log_policy.shape
    lay = RowMajor(b, h, w, max(int(abs(lattice.offsets).max()), 1))
    bi = torch.arange(b, device=log_policy.device)
    pol = torch.exp(log_policy[:, 0])
    pol[bi, :, goal[:, 0], goal[:, 1]] = 0.0
    land = lay.pad(pol.transpose(0, 1))  # (N, cells): pi of move i from each cell
    shifts = [lay.offset(int(dr), int(dc)) for dr, dc in lattice.offsets[0]]
    for i, sh in enumerate(shifts):  # ... moved onto the cell it lands on
        land[i] = torch.roll(land[i], sh)
    land *= lay.inner(log_policy.device)  # nothing lands on the padding (it left the grid)
    bufs = [log_policy.new_zeros(lay.size) for _ in range(2)]
    bufs[0][lay.index(start[:, 0], start[:, 1])] = 1.0
    total = bufs[0].clone()
    cache: dict[tuple[int, int, int], tuple] = {}
    for it, (a, e) in enumerate(lay.reach(start[:, 0], n_steps)):
        key = (a, e, it % 2)
        if key not in cache:
            cur, nxt = bufs[it % 2], bufs[1 - it % 2]
            cache[key] = (nxt[a:e], [(land[i, a:e], cur[a - sh:e - sh])
                                     for i, sh in enumerate(shifts)], total[a:e])
        out, terms, tot = cache[key]
        torch.mul(*terms[0], out=out)
        for x, y in terms[1:]:
            out.addcmul_(x, y)
        tot += out
    return lay.unpad(total.unsqueeze(0)).permute(1, 0, 2, 3)
