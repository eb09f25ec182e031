"""Synthesized demonstrations: avoid, cross-blocking and cross-all (experiments E2-E4).

For a scene with negative obstacles, a new demonstration from the expert's start state to
its goal cell, planned on the lattice (so always feasible) as a shortest path over lattice
states whose step cost is its length in metres times the cells' cost, plus ``turn_cost``
for each steering action and ``backward_cost`` for each backward step: paths keep straight
and steer seldom, as a driver does, instead of zig-zagging between equally long lattice
paths. The areas (``behaviour_masks``):

- road: with ``labels="detected"`` the detected ``road`` label (the road the LiDAR shows,
  pits included: ``offroad_data.mapping.road``), its shoulder (the cells within
  ``shoulder_m`` of it, each costing ``shoulder_cost``) and the cells within 1 m of the
  start and the goal (the expert may begin on a shoulder); a dataset built before that
  label has the cells within ``road_half_width_m`` of the expert's trajectory instead. With
  ``labels="truth"`` the simulator's road mask, widened by 1 m around the expert's
  trajectory (where the expert was);
- positive obstacles: the truth mask, or observed cells whose max height stands more than
  ``max_step_m`` above the local ground (a median of mean heights over ``ground_window_m``);
- negative obstacles: the detected ``negative_obstacle`` mask, every group of it (the build
  has already kept only pits on the road: ``offroad_data.mapping.road``, so the scene's tag
  and synth agree on what is a pit), or the truth's, its connected groups of at least
  ``min_obstacle_cells`` cells;
- drivable: road minus both kinds of obstacle.

Every path keeps to the road's centre as a driver does: each cell costs ``centre_weight``
times (its offset from the centre line / the road's half width) squared more, 0 on the centre
line and ``centre_weight`` at the edge (the simulated driver's own rule, docs/simulator.md),
with the centre line and half width taken from the road above (the line farthest from its
edges; the expert's trajectory where the road is the band round it). With detected labels
every cost term comes from the dataset's channels and detected labels and the scene's start
and goal (``synth_costs``), so a cost function can learn it.

Behaviours:

- ``avoid``: on the drivable area farther than ``half_width_m`` from negative obstacles (the
  vehicle's half width, so that its body, not only its centre, clears them; 0 by default);
  cells within a further ``margin_m`` cost ``1 + clearance_cost``, so the path keeps clear
  of rims where it can.
- ``cross-blocking``: the demonstration crosses when the negative obstacles block the way,
  and is the avoiding path otherwise. When they block it, it is the cheapest path that enters
  a negative obstacle, with cells inside one costing ``cross_cost``, so it crosses where it
  must and not elsewhere. Whether they block it is ``block_rule``'s:

  - ``detour`` (the default): L_free is the shortest path length on the road without
    positive obstacles (negative ones passable), L_avoid the shortest where ``avoid`` may
    go; they block the way when no avoiding path is short enough,
    L_avoid > (1 + detour_ratio) L_free + detour_m (or none exists). The start and goal are
    the expert's, whose line already passes the obstacles, so going round seldom costs any
    length: on simulated drives this rule crosses in a few percent of the scenes.
  - ``road``: they block the way when the vehicle cannot pass them on the road surface
    itself: no lattice path on the drivable area whose centre keeps ``half_width_m`` inside
    the road's edges and ``half_width_m + pass_margin_m`` from every negative obstacle (the
    start and goal cells, and the cells within 1 m of them, count as road: the expert may
    begin on a shoulder). The road surface is the detected ``road`` label with detected
    labels (the band above in datasets without it), the ``road_truth`` label with truth
    labels (the road without its shoulders, both). A driver with a capable vehicle crosses
    a ditch rather than squeeze past it onto the shoulder.
- ``cross-all``: the negative obstacles on the road between start and goal, ordered along
  the line from the start to the goal (with the road label; in older datasets those within
  ``road_half_width_m`` of the expert's trajectory, ordered by where the expert passes
  them); the path must enter the
  core of each (the group eroded by ``core_erosion_cells``, or the whole group when that
  leaves nothing) in that order: a shortest path over (stage, orientation, row, col) where
  entering the next obstacle's core moves to the next stage.

The planner (``planner``):

- ``lattice`` (the default): the search above, with its steering and backward costs, its
  tie-breaks and its stages (a path condition: enter this pit, then that one).
- ``irl``: the path the IRL side plans on the same per-cell cost
  (``latticegraph.cheapest_paths``, what ``offroad_irl.latticepaths.best_path`` plans on the cost
  -R): a move costs the cell it leaves times its length, nothing for steering, and no
  stages, so that a cost function that has learned synth's cost plans the demonstration
  itself. Then ``cross-blocking``, where the obstacles block the way, is the cheapest path
  on ``cross`` (it crosses where that is cheaper than going round, and is kept either way,
  its ``crosses`` saying which), and ``cross-all`` the cheapest on ``cross_all``: ``free``
  with the pit cells at ``cross_all_cost``, so the path enters the pits on its way, not
  each pit on the road whatever the detour. Measured on the study's data
  (docs/experiments.md), that kept the steering cost from making demonstrations no per-cell
  cost reproduces: a planner given synth's exact ``lattice`` cost planned 2.6 cells from
  them (E3), the steering cost of 0.4 m an action accounting for most of it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from scipy import ndimage

from offroad_data.choices import SYNTH_BEHAVIORS
from offroad_data.dataset.scenes import CHANNELS, local_ground
from offroad_data.dataset.shards import SceneRow
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice
from offroad_data.latticegraph import (
    cheapest_paths,
    decode,
    has_parallel_moves,
    moves,
    shortest_path,
)

BLOCK_RULES = ("detour", "road")
PLANNERS = ("lattice", "irl")


@dataclass(frozen=True)
class SynthConfig:
    """The ``[synth]`` section of a config file."""

    road_half_width_m: float = 2.5
    max_step_m: float = 0.3
    ground_window_m: float = 2.0
    min_obstacle_cells: int = 3
    half_width_m: float = 0.0  # avoiding paths keep this far from negative obstacles
    margin_m: float = 0.5
    clearance_cost: float = 3.0
    detour_ratio: float = 0.3
    detour_m: float = 2.0
    cross_cost: float = 2.0
    core_erosion_cells: int = 1
    turn_cost: float = 0.4  # metres of travel one steering action is worth
    backward_cost: float = 20.0
    centre_weight: float = 1.0  # extra cost a cell at the road's edge, over one on its centre
    shoulder_m: float = 1.0  # detected labels: the drivable strip beside the road label
    shoulder_cost: float = 4.0  # a shoulder cell's cost (a road cell: 1 to 1 + centre_weight)
    block_rule: str = "detour"  # cross-blocking: detour (by length) or road (see above)
    pass_margin_m: float = 0.3  # block_rule road: spare beside a pit, beyond half_width_m
    planner: str = "lattice"  # lattice: synth's own search; irl: the IRL side's (module doc)
    cross_all_cost: float = 0.05  # planner irl, cross-all: a pit cell's cost

    def __post_init__(self) -> None:
        if self.block_rule not in BLOCK_RULES:
            raise OffroadDataError(f"block_rule must be one of {', '.join(BLOCK_RULES)}, got "
                                   f"{self.block_rule!r}")
        if self.planner not in PLANNERS:
            raise OffroadDataError(f"planner must be one of {', '.join(PLANNERS)}, got "
                                   f"{self.planner!r}")
        for name, value in asdict(self).items():
            if not isinstance(value, str) and value < 0:
                raise OffroadDataError(f"{name} must not be negative, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (written into a synthesized dataset's provenance)."""
        return asdict(self)


@dataclass(frozen=True)
class Masks:
    """Boolean (H, W) areas of one scene and its negative obstacles (see module docstring)."""

    road: np.ndarray
    positive: np.ndarray
    negative: np.ndarray
    obstacles: list[np.ndarray]  # one mask per negative obstacle on the road, in travel order
    centre_offset: np.ndarray  # (H, W) metres from the road's centre line (the tie-break)
    centre_share: np.ndarray | None = None  # (H, W) offset / half width, 0 to 1 (module doc)
    shoulder: np.ndarray | None = None  # (H, W) the shoulder, part of ``road``

    @property
    def drivable(self) -> np.ndarray:
        return self.road & ~self.positive & ~self.negative


def _label(row: SceneRow, names: list[str], name: str) -> np.ndarray:
    if name not in names:
        raise OffroadDataError(f"scene {row.scene_id}: the dataset has no {name!r} label "
                               f"(labels: {', '.join(names) or 'none'})")
    return row.labels[names.index(name)] > 0


def _arc_length(line: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Arc length along ``line`` (K, 2) of the nearest point to each of (P, 2) points."""
    seg = np.diff(line, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    out = np.zeros(len(points))
    for k, p in enumerate(points):
        den = np.maximum((seg ** 2).sum(1), 1e-12)
        t = np.clip(((p - line[:-1]) * seg).sum(1) / den, 0, 1)
        d = np.hypot(*(line[:-1] + t[:, None] * seg - p).T)
        j = int(np.argmin(d))
        out[k] = cum[j] + t[j] * np.sqrt(den[j])
    return out


def _distance_to_line(points: np.ndarray, line: np.ndarray, step: float = 0.1) -> np.ndarray:
    """Distance (cells) from points to a polyline, through a KD-tree of the line sampled every
    ``step`` cells (so within step / 2 of the exact distance)."""
    from scipy.spatial import cKDTree

    seg = np.diff(line, axis=0)
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step).astype(int), 1)
    dense = np.concatenate([line[:-1][k] + seg[k] * np.arange(n[k])[:, None] / n[k]
                            for k in range(len(seg))] + [line[-1:]]) if len(seg) else line
    return cKDTree(dense).query(points)[0]


def _channel(row: SceneRow, channels: list[str], name: str) -> np.ndarray:
    if name not in channels:
        raise OffroadDataError(f"scene {row.scene_id}: the dataset has no {name!r} channel "
                               f"(channels: {', '.join(channels) or 'none'})")
    return row.features[channels.index(name)]


def behaviour_masks(row: SceneRow, names: list[str], resolution: float, labels: str,
                    cfg: SynthConfig, channels: list[str] | None = None) -> Masks:
    """Road, positive and negative obstacle masks of a scene, and its on-road obstacles."""
    size = row.features.shape[-1]
    rr, cc = np.mgrid[0:size, 0:size]
    centres = np.column_stack([cc.ravel() + 0.5, rr.ravel() + 0.5])
    traj = row.trajectory[:, :2]
    near = _distance_to_line(centres, traj).reshape(size, size) * resolution
    if labels == "truth":
        road = _label(row, names, "road_truth") | (near <= 1.0)
        positive = _label(row, names, "positive_obstacle_truth")
        negative = _label(row, names, "negative_obstacle_truth")
        shoulder = None
        # the centre line is where the road's edges are farthest
        edge = ndimage.distance_transform_edt(road) * resolution
        centre_offset = np.where(road, edge.max() - edge, edge.max() + near)
        share = _centre_share(_label(row, names, "road_truth"), resolution)
    else:
        shoulder = None
        if "road" in names:
            surface = _label(row, names, "road")
            shoulder = ~surface & (ndimage.distance_transform_edt(~surface) * resolution
                                   <= cfg.shoulder_m + 1e-9) if surface.any() else surface
            road = surface | shoulder | _near_ends(row, size, resolution)
            share = _centre_share(surface, resolution)
            edge = ndimage.distance_transform_edt(road) * resolution
            centre_offset = np.where(road, edge.max() - edge, edge.max() + 1.0)
        else:  # a dataset from before the road label: the band round the expert's line
            road = near <= cfg.road_half_width_m
            centre_offset = near
            share = np.clip(near / max(cfg.road_half_width_m, 1e-9), 0.0, 1.0)
        chans = list(CHANNELS) if channels is None else list(channels)
        obs = _channel(row, chans, "observed") > 0
        mean = _channel(row, chans, "mean_height")
        ground = local_ground(mean, obs, round(cfg.ground_window_m / resolution))
        positive = obs & (_channel(row, chans, "max_height") - ground > cfg.max_step_m)
        negative = _label(row, names, "negative_obstacle")
    groups, n = ndimage.label(negative, structure=np.ones((3, 3)))
    keep = np.zeros(n + 1, bool)
    sizes = np.bincount(groups.ravel(), minlength=n + 1)
    # the detected label holds pits only, each kept by the build's detector (one definition)
    keep[1:] = sizes[1:] >= (cfg.min_obstacle_cells if labels == "truth" else 1)
    negative = keep[groups]
    # the expert's own cells are never obstacles of the road it drove
    for cell in (row.start[:2], row.goal):
        positive[cell] = False
        road[cell] = True
    # with the road label nothing below reads the expert's trajectory: the pits on the road
    # between start and goal, in order along the line from one to the other
    from_label = labels != "truth" and "road" in names
    s0 = np.array([row.start[1] + 0.5, row.start[0] + 0.5])
    chord = np.array([row.goal[1] + 0.5, row.goal[0] + 0.5]) - s0
    obstacles, where = [], []
    for g in range(1, n + 1):
        m = groups == g
        # on the road, and near the driven line (not on a stretch of road past the goal)
        on_road = m & road & ~positive
        if not (keep[g] and on_road.any()):
            continue
        r, c = np.nonzero(m)
        centre = np.array([c.mean() + 0.5, r.mean() + 0.5])
        along = float((centre - s0) @ chord / max(float(chord @ chord), 1e-9))
        if (-0.05 <= along <= 1.05 if from_label
                else near[on_road].min() <= cfg.road_half_width_m):
            obstacles.append(m)
            where.append(along if from_label else centre)
    if obstacles:
        key = np.array(where) if from_label else _arc_length(traj, np.array(where))
        order = np.argsort(key, kind="stable")
        obstacles = [obstacles[k] for k in order]
    return Masks(road, positive, negative, obstacles, centre_offset, share, shoulder)


def _near_ends(row: SceneRow, size: int, resolution: float) -> np.ndarray:
    """The cells within 1 m of the scene's start and goal."""
    rr, cc = np.mgrid[0:size, 0:size]
    out = np.zeros((size, size), bool)
    for cell in (row.start[:2], row.goal):
        out |= np.hypot(rr - cell[0], cc - cell[1]) * resolution <= 1.0
    return out


def _centre_share(surface: np.ndarray, resolution: float, reach_m: float = 6.0) -> np.ndarray:
    """Per cell the offset from the road's centre line over the road's half width, 0 on the
    centre line, 1 at the edge and beyond: 1 - e / E, e the cell's distance to the road's
    edge and E the largest such distance within ``reach_m`` (the half width there)."""
    if not surface.any():
        return np.ones(surface.shape)
    e = ndimage.distance_transform_edt(surface) * resolution
    k = max(3, int(round(2 * reach_m / resolution)) | 1)
    half = ndimage.maximum_filter(e, size=k, mode="nearest")
    return np.where(surface & (half > 0), np.clip(1.0 - e / np.maximum(half, 1e-9), 0.0, 1.0),
                    1.0)


def synth_costs(masks: Masks, cfg: SynthConfig, resolution: float, start, goal
                ) -> dict[str, np.ndarray]:
    """The cost maps synth plans each behaviour on (+inf: not entered), from the masks alone:
    ``free`` (the road without positive obstacles: cross-all), ``avoid`` (its area away from
    the pits, dearer near their rims) and ``cross`` (cross-blocking where the pits block the
    way: ``free`` with pit cells at ``cross_cost``); each plus the centre-keeping cost; and
    ``cross_all`` (cross-all with ``planner = "irl"``: ``free`` with pit cells at
    ``cross_all_cost``, no centre cost on them)."""
    centre = (cfg.centre_weight * masks.centre_share ** 2
              if masks.centre_share is not None and cfg.centre_weight > 0 else 0.0)
    if masks.shoulder is not None:  # a shoulder cell costs shoulder_cost in all
        centre = np.where(masks.shoulder, cfg.shoulder_cost - 1.0, centre)
    free = np.where(masks.road & ~masks.positive, 1.0, np.inf)
    area = avoid_area(masks, cfg, resolution, start, goal)
    avoid = np.where(area, 1.0, np.inf)
    if cfg.margin_m > 0 and cfg.clearance_cost > 0:
        gap = ndimage.distance_transform_edt(~masks.negative) * resolution
        near = gap <= cfg.half_width_m + cfg.margin_m
        avoid = np.where(near & area, 1.0 + cfg.clearance_cost, avoid)
    pit = masks.negative & np.isfinite(free)
    cross = np.where(pit, cfg.cross_cost, free)
    return {"free": free + centre, "avoid": avoid + centre, "cross": cross + centre,
            "cross_all": np.where(pit, cfg.cross_all_cost, free + centre)}


def avoid_area(masks: Masks, cfg: SynthConfig, resolution: float, start, goal) -> np.ndarray:
    """Where an avoiding path may go: the drivable area farther than ``half_width_m`` from
    every negative obstacle (the vehicle's half width: its body clears the rim), and the
    start and goal cells."""
    area = masks.drivable.copy()
    if cfg.half_width_m > 0:
        gap = ndimage.distance_transform_edt(~masks.negative) * resolution
        area &= gap > cfg.half_width_m
    area[start[0], start[1]] = area[goal[0], goal[1]] = True
    return area


# Ties between equally cheap lattice paths (a pit with a way round on either side, a swerve
# made early or late) are broken by a secondary cost too small to change which path is the
# cheapest by more than about a millimetre: first fewer steering actions, then closeness to
# the road's centre line; so a scene gives one demonstration of a behaviour, the one a
# careful driver would choose, not whichever of the equals the search met first.
TIE_STEER = 1e-4  # metres per steering action
TIE_CENTRE = 1e-7  # metres per metre of travel and metre off the centre line


def plan_path(cost: np.ndarray, start: tuple[int, int, int], goal: tuple[int, int],
              lattice: Lattice, resolution: float, *, turn_cost: float = 0.0,
              backward_cost: float = 0.0, stages: list[np.ndarray] | None = None,
              centre_offset: np.ndarray | None = None, tie_break: bool = True
              ) -> tuple[np.ndarray, float] | None:
    """Cheapest lattice path and its cost, or None when the goal cannot be reached.

    A step from cell a to b costs its length in metres times (cost[a] + cost[b]) / 2, plus
    ``turn_cost`` when it steers and ``backward_cost`` when it drives backward; cells of
    infinite cost are never entered. With ``stages`` (masks), the path must enter
    stages[0], then stages[1], ... before the goal. With ``tie_break``, the secondary cost
    above (``centre_offset``: metres from the road's centre line of each cell) is added, and
    included in the cost returned.
    """
    h, w = cost.shape
    m, n = lattice.next_orientation.shape
    stages = stages or []
    n_st = len(stages) + 1
    per_stage = m * h * w
    act, src, dst = moves(lattice, h, w)
    j, i = act // n, act % n
    a_cell, b_cell = src % (h * w), dst % (h * w)
    step = 0.5 * (cost.ravel()[a_cell] + cost.ravel()[b_cell])
    fin = np.isfinite(step)
    j, i, src, dst, b_cell, step = j[fin], i[fin], src[fin], dst[fin], b_cell[fin], step[fin]
    off = lattice.offsets[j, i]
    length = np.hypot(off[:, 0], off[:, 1]) * resolution
    steers = lattice.next_orientation[j, i] != j
    weight = (length * step + np.where(steers, turn_cost, 0.0)
              + np.where(lattice.backward[i], backward_cost, 0.0))
    if tie_break:
        weight = weight + TIE_STEER * steers
        if centre_offset is not None:
            weight = weight + TIE_CENTRE * length * centre_offset.ravel()[b_cell]
    src_all, dst_all = [], []
    for s in range(n_st):
        nxt_stage = np.full(len(dst), s)
        if s < len(stages):
            nxt_stage[stages[s].ravel()[b_cell]] = s + 1
        src_all.append(s * per_stage + src)
        dst_all.append(nxt_stage * per_stage + dst)
    goals = (n_st - 1) * per_stage + (np.arange(m) * h + goal[0]) * w + goal[1]
    s0 = (start[2] * h + start[0]) * w + start[1]
    if stages and stages[0][start[0], start[1]]:
        s0 += per_stage  # the start already lies in the first stage's mask
    got = shortest_path(n_st * per_stage, np.concatenate(src_all), np.concatenate(dst_all),
                        np.tile(weight, n_st), s0, goals,
                        parallel=has_parallel_moves(lattice))
    if got is None:
        return None
    states, total = got
    return decode(np.array(states) % per_stage, h, w), total


@dataclass(frozen=True)
class SynthResult:
    path: np.ndarray | None
    reason: str | None  # why the scene was skipped
    crosses: bool = False
    figures: dict[str, float] | None = None
    cost: np.ndarray | None = None  # the (H, W) cost map the path was planned on


def synthesize(row: SceneRow, names: list[str], behavior: str, lattice: Lattice,
               resolution: float, *, labels: str = "detected",
               cfg: SynthConfig | None = None, channels: list[str] | None = None
               ) -> SynthResult:
    """The demonstration of ``behavior`` for one scene, or the reason it cannot be made.
    ``channels`` are the dataset's channel names (its info.json; default: this build's)."""
    cfg = cfg or SynthConfig()
    if behavior not in SYNTH_BEHAVIORS:
        raise OffroadDataError(f"behaviour must be one of {', '.join(SYNTH_BEHAVIORS)}, got "
                               f"{behavior!r}")
    masks = behaviour_masks(row, names, resolution, labels, cfg, channels)
    if not masks.negative.any():
        return SynthResult(None, "no negative obstacle in the scene")
    start, goal = tuple(int(x) for x in row.start), tuple(int(x) for x in row.goal)
    if masks.negative[start[:2]] or masks.negative[goal]:
        return SynthResult(None, "the start or the goal lies in a negative obstacle")
    kw = {"turn_cost": cfg.turn_cost, "backward_cost": cfg.backward_cost,
          "centre_offset": masks.centre_offset}
    costs = synth_costs(masks, cfg, resolution, start, goal)
    free, avoid_cost = costs["free"], costs["avoid"]
    area = np.isfinite(avoid_cost)
    irl = cfg.planner == "irl"

    def plan(cost: np.ndarray, stages: list[np.ndarray] | None = None) -> np.ndarray | None:
        if irl:  # the IRL side's plan on the cost: no steering cost, no stages
            return cheapest_paths(cost[None], np.array([start]), np.array([goal]), lattice)[0]
        got = plan_path(cost, start, goal, lattice, resolution, stages=stages, **kw)
        return None if got is None else got[0]

    def enters(path: np.ndarray, mask: np.ndarray) -> bool:
        return bool(mask[path[:, 0], path[:, 1]].any())

    def avoiding(figures: dict[str, float] | None = None) -> SynthResult:
        path = plan(avoid_cost)
        if path is None:
            return SynthResult(None, "no path avoids the negative obstacles on the drivable area"
                               if figures is None else "the obstacles do not block the way, "
                               "but no avoiding path keeps clear of them", figures=figures)
        return SynthResult(path, None, False, figures, avoid_cost)

    def crossing(figures: dict[str, float]) -> SynthResult:
        """Where the obstacles block the way: the cheapest path on ``cross`` that enters one
        (with planner irl: the cheapest path on ``cross``, which enters one where crossing
        is cheaper than going round)."""
        path = plan(costs["cross"], [masks.negative])
        if path is None:
            return SynthResult(None, "the obstacles block the way, but no path crosses one",
                               figures=figures)
        return SynthResult(path, None, enters(path, masks.negative), figures, costs["cross"])

    if behavior == "avoid":
        return avoiding()
    if behavior == "cross-blocking" and cfg.block_rule == "road":
        passable = _passable_on_road(row, names, masks, cfg, resolution, lattice, start, goal,
                                     labels)
        figures = {"passable_on_road": float(passable)}
        return avoiding(figures) if passable else crossing(figures)
    if behavior == "cross-blocking":
        lengths = {}
        for name, c in (("free", np.where(np.isfinite(free), 1.0, np.inf)),
                        ("avoid", np.where(area, 1.0, np.inf))):
            got = plan_path(c, start, goal, lattice, resolution, tie_break=False)
            lengths[name] = got[1] if got else np.inf
        if not np.isfinite(lengths["free"]):
            return SynthResult(None, "no path from start to goal on the road")
        limit = (1.0 + cfg.detour_ratio) * lengths["free"] + cfg.detour_m
        figures = {"free_m": lengths["free"], "avoid_m": lengths["avoid"], "limit_m": limit}
        return avoiding(figures) if lengths["avoid"] <= limit else crossing(figures)
    # cross-all
    if not masks.obstacles:
        return SynthResult(None, "no negative obstacle on the road")
    if irl:
        path = plan(costs["cross_all"])
        if path is None:
            return SynthResult(None, "no path on the road from start to goal")
        return SynthResult(path, None, enters(path, masks.negative),
                           {"obstacles": float(len(masks.obstacles)),
                            "entered": float(sum(enters(path, ob) for ob in masks.obstacles))},
                           costs["cross_all"])
    cores = []
    passable = np.isfinite(free)
    for ob in masks.obstacles:
        core = ndimage.binary_erosion(ob, iterations=cfg.core_erosion_cells) \
            if cfg.core_erosion_cells else ob
        core &= passable  # the part on the road: a detected pit may reach beyond it
        cores.append(core if core.any() else ob & passable)
    path = plan(free, cores)
    if path is None:
        return SynthResult(None, "no path on the road passes through every negative obstacle "
                                 "in order")
    return SynthResult(path, None, True, {"obstacles": float(len(cores))}, free)


def _passable_on_road(row: SceneRow, names: list[str], masks: Masks, cfg: SynthConfig,
                      resolution: float, lattice: Lattice, start, goal, labels: str) -> bool:
    """``block_rule = "road"``: whether a lattice path from start to goal keeps its centre
    ``half_width_m`` inside the road surface and ``half_width_m + pass_margin_m`` from every
    negative obstacle (the module docstring)."""
    # the road surface: the truth's where the demonstrations are planned on the truth, else
    # the one the LiDAR shows (the road label, or the band of older datasets)
    surface = (_label(row, names, "road_truth") if labels == "truth"
               else _label(row, names, "road") if "road" in names else masks.road)
    inside = ndimage.distance_transform_edt(surface) * resolution > cfg.half_width_m
    inside |= _near_ends(row, surface.shape[0], resolution)
    gap = ndimage.distance_transform_edt(~masks.negative) * resolution
    area = masks.drivable & inside & (gap > cfg.half_width_m + cfg.pass_margin_m)
    area[start[0], start[1]] = area[goal[0], goal[1]] = True
    return plan_path(np.where(area, 1.0, np.inf), start, goal, lattice, resolution,
                     tie_break=False) is not None


def synth_row(row: SceneRow, path: np.ndarray, behavior: str, resolution: float) -> SceneRow:
    """The source scene with a new demonstration: continuous trajectory at cell centres,
    timed at the expert's mean speed over the window."""
    seg = np.hypot(*np.diff(path[:, :2], axis=0).T) * resolution
    dist = np.concatenate([[0.0], np.cumsum(seg)])
    expert = row.trajectory
    exp_len = float(np.hypot(*np.diff(expert[:, :2], axis=0).T).sum() * resolution)
    duration = float(expert[-1, 2] - expert[0, 2]) if len(expert) > 1 else 0.0
    speed = exp_len / duration if duration > 0 else 1.0
    traj = np.column_stack([path[:, 1] + 0.5, path[:, 0] + 0.5,
                            expert[0, 2] + dist / max(speed, 1e-3)])
    quality = dict(row.quality)
    quality.update({"lattice_fit_mean_cells": 0.0, "lattice_fit_max_cells": 0.0,
                    "trajectory_length_m": float(dist[-1])})
    return replace(row, scene_id=f"{row.scene_id}-{behavior}", behavior=behavior,
                   derived_from=row.scene_id, trajectory=traj, lattice_path=path,
                   start=tuple(int(x) for x in path[0]),
                   goal=(int(path[-1, 0]), int(path[-1, 1])), quality=quality)
