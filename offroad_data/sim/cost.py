"""The hidden true cost of the simulated world, and the line the expert drives by it.

The true cost of a place is what the simulated driver pays per cell it drives its centre
through (the numbers are ``[driver]`` keys, defaults in brackets):

    on the road        1 + centre_weight * (d / half width)^2     [1 at the centre, 2 at the edge]
    on the shoulder    shoulder_cost                               [4]
    beyond it          offroad_cost (rough ground)                 [10]
    near a pit         + pit_cost within the pit grown by half the vehicle's width
                       plus avoid_margin (the clearance the driver keeps)   [100]
    obstacle           obstacle_cost on a positive obstacle's footprint     [200]

The driver's line is the lateral offset profile d(s) along the road that minimises, by
dynamic programming over offsets 0.1 m apart every 0.5 m of road, the sum of that cost along
the vehicle's body (rear axle to front axle) plus ``smoothness`` times the squared lateral
slope, with the slope bounded by ``max_lateral_slope``. Its personal noise is a preference:
the centre term is measured from an offset of its own, drawn once per drive within
+-``preference_bias`` and varying slowly by at most ``preference_noise``; so two drives of
one road differ by a consistent lean, not by a random wander, and where the road leaves one
good way past a pit both take it. The true cost (without the preference) is written into the
truth's ``grid.npz`` as ``true_cost``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from offroad_data.sim.noise import noise_1d

if TYPE_CHECKING:
    from offroad_data.sim.world import World

LINE_DS = 0.5  # metres along the road between the line's samples
LINE_DD = 0.1  # metres between the lateral offsets it chooses from


def pit_clearance(world: World) -> float:
    """How far beyond a pit's rim the vehicle centre pays the pit's cost, metres."""
    cfg = world.config
    return 0.5 * cfg.vehicle.width + cfg.driver.avoid_margin


def near_pit(world: World, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """True where the vehicle centre would bring its body within the clearance of a pit:
    inside the pit's ellipse with both half axes grown by ``pit_clearance``."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r = pit_clearance(world)
    out = np.zeros(x.shape, dtype=bool)
    if not world.pits or x.size == 0:
        return out
    x0, x1, y0, y1 = x.min() - r, x.max() + r, y.min() - r, y.max() + r
    for p in world.pits:
        if p.x + p.radius < x0 or p.x - p.radius > x1 or p.y + p.radius < y0 \
                or p.y - p.radius > y1:
            continue
        dx, dy = x - p.x, y - p.y
        c, s = np.cos(p.yaw), np.sin(p.yaw)
        u = (dx * c + dy * s) / (p.half_length + r)
        v = (-dx * s + dy * c) / (p.half_width + r)
        out |= u * u + v * v < 1.0
    return out


def road_cost(world: World, d: np.ndarray, half_width: np.ndarray,
              prefer: np.ndarray | float = 0.0) -> np.ndarray:
    """The cost of the road, its shoulder and the ground beyond at lateral offset ``d``
    (the centre term measured from ``prefer``; 0 for the true cost)."""
    dr = world.config.driver
    d = np.asarray(d, dtype=np.float64)
    on_road = 1.0 + dr.centre_weight * ((d - prefer) / half_width) ** 2
    beyond = np.abs(d) - half_width
    return np.where(beyond <= 0, on_road,
                    np.where(beyond <= world.config.road.shoulder, dr.shoulder_cost,
                             dr.offroad_cost))


def true_cost(world: World, x: np.ndarray, y: np.ndarray,
              positive: np.ndarray | None = None, *,
              located: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The true cost at world points (x, y), float32; ``positive`` the positive-obstacle
    mask at the same points where known; ``located`` the road's ``locate`` of the points
    where the caller has it."""
    dr = world.config.driver
    _, d, hw = (located if located is not None
                else world.road.locate(np.asarray(x), np.asarray(y)))
    cost = road_cost(world, np.where(np.isfinite(d), d, 1e9), hw)
    cost = cost + dr.pit_cost * near_pit(world, x, y)
    if positive is not None:
        cost = np.where(np.asarray(positive, bool), np.maximum(cost, dr.obstacle_cost), cost)
    return cost.astype(np.float32)


def preferred_offset(world: World, s: np.ndarray) -> np.ndarray:
    """The driver's own preferred lateral offset along the road: one lean per drive plus a
    slow variation, bounded by preference_bias + preference_noise."""
    dr = world.config.driver
    rng = np.random.default_rng([world.config.seed, 404])
    lean = dr.preference_bias * rng.uniform(-1.0, 1.0)
    vary = noise_1d(np.asarray(s, np.float64), wavelength=dr.preference_wavelength,
                    seed=world.config.seed * 7 + 17)
    return lean + dr.preference_noise * np.clip(vary, -1.0, 1.0)


def driver_line(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Arc lengths s (every LINE_DS m of the road) and the lateral offset the driver holds at
    each: the minimum of the line cost described above (exact over the offset grid)."""
    cfg = world.config
    dr = cfg.driver
    road = world.road
    s = np.arange(road.s[0], road.s[-1] + 1e-9, LINE_DS)
    reach = float(road.half_width.max() + cfg.road.shoulder - 0.5 * cfg.vehicle.width)
    n_d = int(np.floor(reach / LINE_DD))
    d = np.arange(-n_d, n_d + 1) * LINE_DD
    cx, cy, heading = road.at(s)
    hw = road.half_width_at(s)
    # the centre of every (s, d): normal to the left of the heading
    px = cx[:, None] - np.sin(heading)[:, None] * d[None]
    py = cy[:, None] + np.cos(heading)[:, None] * d[None]
    # the body covers the rear axle to the front axle: the pit cost of all its samples
    pit = near_pit(world, px, py).astype(np.float64)
    ahead = int(np.ceil(cfg.vehicle.wheelbase / LINE_DS))
    body = pit.copy()
    for k in range(1, ahead + 1):
        body[:-k] = np.maximum(body[:-k], pit[k:])
    body[1:] = np.maximum(body[1:], pit[:-1])  # the rear overhang
    prefer = preferred_offset(world, s)
    cost = road_cost(world, d[None], hw[:, None], prefer[:, None]) + dr.pit_cost * body
    # no part of the vehicle off the shoulder
    cost = np.where(np.abs(d)[None] <= (hw + cfg.road.shoulder - 0.5 * cfg.vehicle.width)[:, None],
                    cost, 1e6)
    cost *= LINE_DS
    if dr.line_knot_spacing > 0:
        every = int(round(dr.line_knot_spacing / LINE_DS))
        kappa = road.curvature_at(s)
        bound = dr.line_curvature_share * np.tan(np.radians(cfg.vehicle.max_steer_deg)) \
            / cfg.vehicle.wheelbase
        return s, bounded_line(cost, d, every, kappa, bound, dr.max_lateral_slope,
                               dr.smoothness)
    reach_steps = max(1, int(np.floor(dr.max_lateral_slope * LINE_DS / LINE_DD + 1e-9)))
    steps = np.arange(-reach_steps, reach_steps + 1)
    step_cost = dr.smoothness * (steps * LINE_DD / LINE_DS) ** 2 * LINE_DS
    return s, d[cheapest_line(cost, step_cost)]


def line_curvature(d: np.ndarray, every: int, kappa: np.ndarray) -> np.ndarray:
    """The curvature of the line of offsets ``d`` (one per LINE_DS row, straight between
    knots ``every`` rows apart) at its inner knots: the road's curvature there, as a curve
    ``d`` from the centreline sees it (1 / (R - d)), plus the second difference of the
    knots' offsets over the knot spacing squared (small slopes)."""
    knots = d[::every]
    h = every * LINE_DS
    k = kappa[::every][1:-1]
    return k / (1.0 - k * knots[1:-1]) + (knots[2:] - 2 * knots[1:-1] + knots[:-2]) / h**2


def bounded_line(cost: np.ndarray, d: np.ndarray, every: int, kappa: np.ndarray,
                 bound: float, max_slope: float, smoothness: float) -> np.ndarray:
    """The offsets (one per row of ``cost``, (N, D) over the offsets ``d``) of the cheapest
    line whose knots, ``every`` rows apart, take offsets of ``d`` and whose rows between
    knots lie on the straight between them (rounded to the nearest offset): the sum of the
    rows' costs plus ``smoothness`` times the squared slope per metre, the slope at most
    ``max_slope`` and the curvature at every inner knot (``line_curvature``) at most
    ``bound`` in magnitude. Exact over the knots' offsets (dynamic programming over pairs of
    knots). Where no line keeps the bound (a road bend tighter than it at an offset), the
    bound is lifted at that knot only."""
    n_s, n_d = cost.shape
    h = every * LINE_DS
    n_k = (n_s - 1) // every + 1
    last = (n_k - 1) * every
    a, b = np.meshgrid(np.arange(n_d), np.arange(n_d), indexing="ij")
    frac = np.arange(every) / every  # the rows from one knot up to (not) the next
    rows_at = np.clip(np.rint(a[None] + (b - a)[None] * frac[:, None, None]).astype(np.int64),
                      0, n_d - 1)  # (every, D, D): the offset index of each row
    slope = (d[b] - d[a]) / h
    step = np.where(np.abs(slope) <= max_slope + 1e-9, smoothness * slope**2 * h, np.inf)

    def segment(k: int) -> np.ndarray:  # (D, D): knot k at a to knot k + 1 at b
        r0 = k * every
        return cost[r0 + np.arange(every)[:, None, None], rows_at].sum(axis=0) + step

    # total[a, b]: the cheapest line up to knot k with knots k - 1 at a and k at b
    if n_k < 2:
        raise ValueError(f"a line of {n_s} rows has no two knots {every} rows apart")
    total = segment(0)
    back = []
    second = d[None, None, :] - 2 * d[None, :, None] + d[:, None, None]  # (a, b, c)
    for k in range(1, n_k - 1):
        kap = kappa[k * every]
        curv = kap / (1.0 - kap * d)[None, :, None] + second / h**2
        ok = np.abs(curv) <= bound
        ok |= ~ok.any(axis=(0, 2), keepdims=True)  # a bend too tight for any line here
        cand = np.where(ok, total[:, :, None], np.inf)  # (a, b, c)
        arg = np.argmin(cand, axis=0)  # (b, c)
        total = np.take_along_axis(cand, arg[None], axis=0)[0] + segment(k)
        back.append(arg)
    # the last knot's row pays its own cost; rows after it (none when every divides N - 1)
    # keep its offset
    total = total + cost[last][None, :]
    i, j = np.unravel_index(int(np.argmin(total)), total.shape)
    knots = [j, i]
    for arg in reversed(back):
        i, j = int(arg[i, j]), i
        knots.append(i)
    knots = np.array(knots[::-1])
    out = np.empty(n_s, np.int64)
    for k in range(n_k - 1):
        out[k * every:(k + 1) * every] = rows_at[:, knots[k], knots[k + 1]]
    out[last:] = knots[-1]
    return d[out]


def cheapest_line(cost: np.ndarray, step_cost: np.ndarray) -> np.ndarray:
    """The column index at each row of (N, D) ``cost`` that minimises the sum of the costs
    of the cells taken plus ``step_cost[j]`` for each move of j - q columns between rows
    (``step_cost`` has 2q + 1 entries: moves of -q..q columns; no larger move). Exact (dynamic
    programming); ties are broken the same way every time."""
    n_s, n_d = cost.shape
    q = (len(step_cost) - 1) // 2
    cols = np.arange(n_d)
    total = cost[0].astype(np.float64)
    back = np.zeros((n_s, n_d), np.int64)
    for k in range(1, n_s):
        best = np.full(n_d, np.inf)
        arg = np.zeros(n_d, np.int64)
        for j, st in enumerate(range(-q, q + 1)):  # from column t - st to column t
            src = np.roll(total, st) + step_cost[j]
            if st > 0:
                src[:st] = np.inf
            elif st < 0:
                src[st:] = np.inf
            better = src < best
            best = np.where(better, src, best)
            arg = np.where(better, cols - st, arg)
        total = best + cost[k]
        back[k] = arg
    idx = np.empty(n_s, np.int64)
    idx[-1] = int(np.argmin(total))
    for k in range(n_s - 1, 0, -1):
        idx[k - 1] = back[k, idx[k]]
    return idx
