"""The planner's and visitation's kernels as they stood at commit 02421cb, before they were
rewritten for speed (#27): the reference the new kernels must agree with to 1e-5 relative
(tests/test_planning.py::test_the_kernels_agree_with_the_previous_ones). Kept verbatim; not
used by the toolkit. The two kernels 02421cb shares with today's (the swept value iteration
and the general push) are imported rather than copied."""

from __future__ import annotations

import torch

from offroad_data.lattice import Lattice
from offroad_irl.latticeindex import Tables, circulant, lattice_tables
from offroad_irl.planning import (
    _UNREACHED,
    NEG,
    _group_lengths,
    _shifted,
    _value_iteration_swept_inplace,
    length_rewards,
)
from offroad_irl.visitation import _visitation_general


def reference_value_iteration(reward, goal, lattice: Lattice, n_iter: int, discount: float,
                              move_reward: str) -> tuple[torch.Tensor, torch.Tensor]:
    """V and the padded V last read, by the kernels of 02421cb (no autograd; no swept
    lattice but through the length rewards, as then)."""
    t = lattice_tables(lattice)
    with torch.no_grad():
        if move_reward == "length":
            by_group = _group_lengths(t)
            if by_group is not None:
                return _value_iteration_inplace(reward, goal, t, lattice.n_orientations,
                                                n_iter, discount, group_lengths=by_group)
            return _value_iteration_swept_inplace(reward, length_rewards(reward, lattice), goal,
                                                  lattice, t.pad, n_iter, discount)
        return _value_iteration_inplace(reward, goal, t, lattice.n_orientations, n_iter,
                                        discount)


def _value_iteration_inplace(reward, goal, t: Tables, m: int, n_iter: int, discount: float,
                             group_lengths: list[float] | None = None):
    """The same iterations in preallocated buffers (no autograd): a pairwise logaddexp per
    group of shifted maps, then over each orientation's successor groups. With
    ``group_lengths`` (move_reward "length") each group adds length x R(s) before the
    successor groups are combined, instead of R(s) after."""
    b, h, w = reward.shape
    p = t.pad
    dev, dt = reward.device, reward.dtype
    bi = torch.arange(b, device=dev)
    gr, gc = goal[:, 0] + p, goal[:, 1] + p
    succ = t.pull_succ.to(dev)
    vp = torch.full((b, m, h + 2 * p, w + 2 * p), NEG, dtype=dt, device=dev)
    vint = vp[:, :, p:p + h, p:p + w]
    src = vp if discount == 1.0 else torch.empty_like(vp)
    parts = torch.empty((b, len(t.pull_groups), h, w), dtype=dt, device=dev)
    acc = torch.empty((b, m, h, w), dtype=dt, device=dev)
    r = reward.unsqueeze(1)
    r_group = None
    if group_lengths is not None:
        ell = torch.as_tensor(group_lengths, dtype=dt, device=dev)
        r_group = reward.unsqueeze(1) * ell[None, :, None, None]  # (B, groups, H, W)
    for it in range(n_iter):
        vp[bi, :, gr, gc] = 0.0
        if discount != 1.0:
            torch.mul(vp, discount, out=src)
        for k, grp in enumerate(t.pull_groups):
            maps = [_shifted(src, g, dr, dc, p, h, w) for g, dr, dc in grp]
            out = parts[:, k]
            if len(maps) == 1:
                out.copy_(maps[0])
            else:
                torch.logaddexp(maps[0], maps[1], out=out)
                for extra in maps[2:]:
                    torch.logaddexp(out, extra, out=out)
        if r_group is not None:
            parts += r_group
        torch.index_select(parts, 1, succ[:, 0], out=acc)
        for s in range(1, succ.shape[1]):
            torch.logaddexp(acc, parts.index_select(1, succ[:, s]), out=acc)
        if it == n_iter - 1:
            src = src.clone()  # the maps Q reads, before V is overwritten
        if r_group is None:
            torch.add(acc, r, out=vint)
        else:
            vint.copy_(acc)
        if discount != 1.0 or r_group is not None:  # the sentinel lifted; put it back
            vint.masked_fill_(vint < _UNREACHED, NEG)
    return vint.clone(), src


def reference_visitation(log_policy, start, goal, lattice: Lattice, n_steps: int):
    """Visits per orientation by the kernels of 02421cb (no swept lattice)."""
    t = lattice_tables(lattice)
    with torch.no_grad():
        if t.push_src is not None and circulant(t.push_src, lattice.n_orientations) is not None:
            return _visitation_structured(log_policy, start, goal, t, n_steps)
        return _visitation_general(log_policy, start, goal, t, n_steps)[0]


def _visitation_structured(log_policy, start, goal, t: Tables, n_steps: int) -> torch.Tensor:
    """Each target orientation k takes D shifted maps, slot s of each from orientation
    J[s, k] = k + c[s] (mod M; a lattice whose ``circulant`` is not None): per step one
    multiply-add per (slot, offset, orientation, cell), then D x M shifted reads."""
    b, m, n, h, w = log_policy.shape
    p = t.pad
    dev = log_policy.device
    bi = torch.arange(b, device=dev)
    src = t.push_src.to(dev)  # (S, M)
    act = t.push_action.to(dev)  # (S, D, M)
    n_slots, n_off = act.shape[:2]
    # pol[b, s, d, k] = pi[b, J[s, k], action(s, d, k)], 0 for an empty slot
    pol = torch.exp(log_policy)
    pol = torch.cat([pol, pol.new_zeros(b, m, 1, h, w)], 2)
    jj = src[:, None, :].expand(n_slots, n_off, m)
    ii = torch.where(act < 0, n, act)
    pol = pol[:, jj, ii]  # indexed as [b, slot, offset, orientation, row, col]
    shift = circulant(src, m)
    # Orientation wraps around: d lives in two ping-pong buffers padded by q orientations
    # on each side (copies of the far end), so slot s reads orientation k + shift[s] as a
    # view. The pushed mass is gathered instead: D'[k](s) = sum_d A[d, k](s - offset(d, k)),
    # read from A padded with p cells of zeros, so no scatter and no clearing per step.
    q = max(abs(x) for x in shift)
    bufs = [log_policy.new_zeros(b, m + 2 * q, h, w) for _ in range(2)]
    bufs[0][bi, q + start[:, 2], start[:, 0], start[:, 1]] = 1.0
    total = bufs[0][:, q:q + m].clone()
    acc_pad = log_policy.new_zeros(b, n_off, m, h + 2 * p, w + 2 * p)
    acc = acc_pad[..., p:p + h, p:p + w]
    reads = [[acc_pad[:, dd, k, p - t.push_offset[dd][k][0]:p - t.push_offset[dd][k][0] + h,
                      p - t.push_offset[dd][k][1]:p - t.push_offset[dd][k][1] + w]
              for dd in range(n_off)] for k in range(m)]
    for it in range(n_steps):
        cur, nxt = bufs[it % 2], bufs[(it + 1) % 2]
        if q:
            cur[:, :q] = cur[:, m:m + q]
            cur[:, m + q:] = cur[:, q:2 * q]
        cur[bi, :, goal[:, 0], goal[:, 1]] = 0.0  # absorbed: counted on arrival, not pushed on
        sources = [cur[:, q + c:q + c + m].unsqueeze(1) for c in shift]
        torch.mul(pol[:, 0], sources[0], out=acc)
        for s in range(1, n_slots):
            acc.addcmul_(pol[:, s], sources[s])
        for k in range(m):
            out = nxt[:, q + k]
            if n_off == 1:
                out.copy_(reads[k][0])
            else:
                torch.add(reads[k][0], reads[k][1], out=out)
                for extra in reads[k][2:]:
                    out += extra
        total += nxt[:, q:q + m]
    return total
