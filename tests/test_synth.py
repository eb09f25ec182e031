"""Synthesized behaviours (avoid, cross-blocking, cross-all) and the E1-E4 split."""

from __future__ import annotations

import hashlib
import heapq
import json
from pathlib import Path

import numpy as np
import pytest
import synth_scenes
from click.testing import CliRunner
from scipy import ndimage

from cli.data import main as data_cli
from offroad_data.dataset.shards import read_info, read_rows
from offroad_data.demos.split import (
    SplitConfig,
    _overlap,
    footprint,
    same_scenes,
    split_experiments,
    stretches,
)
from offroad_data.demos.synth import SynthConfig, avoid_area, behaviour_masks, synthesize
from offroad_data.demos.synthio import synth_dataset
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice

REPO = Path(__file__).resolve().parents[1]
LATTICE = Lattice.kinematic()


def digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def shortest_length(allowed: np.ndarray, start, goal, res: float) -> float:
    """Independent search: Dijkstra over lattice states, step length in metres, both cells of
    every step allowed."""
    h, w = allowed.shape
    dist = {tuple(start): 0.0}
    heap = [(0.0, tuple(start))]
    while heap:
        d, s = heapq.heappop(heap)
        if d > dist[s]:
            continue
        if s[:2] == tuple(goal):
            return d
        for i in range(LATTICE.n_actions):
            r, c, o = LATTICE.step(s, i)
            if 0 <= r < h and 0 <= c < w and allowed[r, c]:
                nd = d + np.hypot(r - s[0], c - s[1]) * res
                if nd < dist.get((r, c, o), np.inf):
                    dist[(r, c, o)] = nd
                    heapq.heappush(heap, (nd, (r, c, o)))
    return np.inf


def pit_groups(mask: np.ndarray, road: np.ndarray, min_cells: int = 3) -> list[np.ndarray]:
    groups, n = ndimage.label(mask, structure=np.ones((3, 3)))
    out = []
    for g in range(1, n + 1):
        m = groups == g
        if m.sum() >= min_cells and (m & road).any():
            out.append(m)
    return out


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    return synth_scenes.designed(tmp_path_factory.mktemp("synth") / "designed")


def _synth(folder, behavior, labels="truth", cfg=None):
    info = read_info(folder)
    out = {}
    for row in read_rows(folder):
        out[row.scene_id] = (row, synthesize(row, info["labels"], behavior, LATTICE,
                                             info["grid"]["resolution"], labels=labels,
                                             cfg=cfg))
    return out


def test_behaviours_on_designed_scenes(designed):
    avoid = _synth(designed, "avoid")
    block = _synth(designed, "cross-blocking")
    every = _synth(designed, "cross-all")
    kinds = ["none", "side", "gap", "blocking", "two"]
    for k, sid in enumerate(sorted(avoid)):
        kind = kinds[k]
        row, a = avoid[sid]
        neg = synth_scenes.pits(None if kind == "none" else kind)
        if kind == "none":
            assert a.reason == "no negative obstacle in the scene"
            continue
        for res in (a, block[sid][1], every[sid][1]):
            if res.path is not None:
                p = res.path
                assert LATTICE.is_feasible(p)
                assert tuple(p[0]) == row.start and tuple(p[-1, :2]) == row.goal
        if kind == "blocking":
            assert a.path is None and "no path avoids" in a.reason
            assert block[sid][1].crosses
        else:
            assert not neg[a.path[:, 0], a.path[:, 1]].any()
            assert ((a.path[:, 1] >= synth_scenes.ROAD[0])
                    & (a.path[:, 1] < synth_scenes.ROAD[1])).all()  # on the road
        if kind in ("side", "two"):
            assert not block[sid][1].crosses  # a straight path avoids them: nothing blocks
        p = every[sid][1].path
        groups = pit_groups(neg, np.ones_like(neg))
        first = [int(np.nonzero(g[p[:, 0], p[:, 1]])[0][0]) for g in groups]
        assert len(first) == len(groups) >= 1
        # in the order of travel: the expert drives up, so lower pits (larger rows) come first
        by_row = np.argsort([-np.nonzero(g)[0].mean() for g in groups])
        assert np.all(np.diff(np.array(first)[by_row]) > 0)


@pytest.mark.parametrize("ratio,metres,half", [(0.3, 2.0, 0.0), (0.0, 0.0, 0.0),
                                               (0.0, 0.5, 0.0), (1.0, 10.0, 0.0),
                                               (0.0, 0.5, 0.8)])
def test_cross_blocking_crosses_exactly_when_no_avoiding_path_is_short_enough(
        designed, sample_shards, ratio, metres, half):
    cfg = SynthConfig(detour_ratio=ratio, detour_m=metres, half_width_m=half)
    seen = set()
    for folder in (designed, sample_shards):
        info = read_info(folder)
        for row, res in _synth(folder, "cross-blocking", cfg=cfg).values():
            if res.path is None and res.reason == "no negative obstacle in the scene":
                continue
            m = behaviour_masks(row, info["labels"], 0.25, "truth", cfg)
            free = shortest_length(m.road & ~m.positive, row.start, row.goal, 0.25)
            area = avoid_area(m, cfg, 0.25, row.start, row.goal)
            avoid = shortest_length(area, row.start, row.goal, 0.25)
            blocked = avoid > (1 + ratio) * free + metres
            assert res.crosses == blocked, (row.scene_id, free, avoid)
            assert res.figures["free_m"] == pytest.approx(free, abs=1e-6)
            crossed = m.negative[res.path[:, 0], res.path[:, 1]].any()
            assert crossed == blocked
            seen.add(blocked)
    if (ratio, metres) == (0.0, 0.0) or half > 0:
        assert seen == {True, False}  # both cases occur


def test_synth_on_the_sample_with_ground_truth(sample_shards, tmp_path):
    before = digests(sample_shards)
    runner = CliRunner()
    outs = {}
    for behavior in ("avoid", "cross-blocking", "cross-all"):
        out = tmp_path / behavior
        res = runner.invoke(data_cli, ["synth", str(sample_shards), "--behavior", behavior,
                                       "--labels", "truth", "--out", str(out), "--quiet"])
        assert res.exit_code == 0, res.output
        assert "wrote" in res.output
        outs[behavior] = out
    assert digests(sample_shards) == before  # SRC untouched
    src = {r.scene_id: r for r in read_rows(sample_shards)}
    info = read_info(sample_shards)
    names = info["labels"]
    for behavior, out in outs.items():
        oinfo = read_info(out)
        assert oinfo["channels"] == info["channels"] and oinfo["labels"] == names
        assert oinfo["provenance"]["synth"]["behavior"] == behavior
        assert oinfo["provenance"]["synth"]["source_dataset"] == str(sample_shards)
        rows = read_rows(out)
        assert rows
        for r in rows:
            base = src[r.derived_from]
            assert r.behavior == behavior and r.scene_id == f"{base.scene_id}-{behavior}"
            assert tuple(r.start) == tuple(base.start) and tuple(r.goal) == tuple(base.goal)
            assert LATTICE.is_feasible(r.lattice_path)
            p = r.lattice_path
            pits = r.labels[names.index("negative_obstacle_truth")] > 0
            road = r.labels[names.index("road_truth")] > 0
            turns = np.mean(p[1:, 2] != p[:-1, 2])
            assert turns < 0.2, "paths steer seldom"
            if behavior == "avoid":
                assert not pits[p[:, 0], p[:, 1]].any()
            if behavior == "cross-all":
                for g in pit_groups(pits, road):
                    assert g[p[:, 0], p[:, 1]].any(), r.scene_id
    res = runner.invoke(data_cli, ["inspect", str(sample_shards), *map(str, outs.values()),
                                   "--scene", rows[0].derived_from])
    assert res.exit_code == 0, res.output
    for behavior in ("expert", "avoid", "cross-blocking", "cross-all"):
        assert behavior in res.output
    png = tmp_path / "behaviours.png"
    res = runner.invoke(data_cli, ["render", str(sample_shards), *map(str, outs.values()),
                                   "--scene", rows[0].derived_from, "--out", str(png)])
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000


def test_synth_refusals(designed, tmp_path):
    with pytest.raises(OffroadDataError, match="must not be the source"):
        synth_dataset(designed, designed, "avoid", overwrite=True)
    synth_dataset(designed, tmp_path / "a", "avoid", labels="truth")
    with pytest.raises(OffroadDataError, match="already holds a dataset"):
        synth_dataset(designed, tmp_path / "a", "avoid", labels="truth")
    bad = tmp_path / "bad.toml"
    bad.write_text("[synth]\ndetour = 3\n")
    res = CliRunner().invoke(data_cli, ["synth", str(designed), "--behavior", "avoid",
                                        "--out", str(tmp_path / "b"), "--config", str(bad)])
    assert res.exit_code == 1 and "bad.toml [synth]: unknown key(s) detour" in res.output
    flat = synth_scenes.write(tmp_path / "flat", [synth_scenes.scene(0, None)])
    with pytest.raises(OffroadDataError, match="no scene allows cross-all"):
        synth_dataset(flat, tmp_path / "c", "cross-all")
    assert not (tmp_path / "c" / "info.json").exists()


def test_split_keeps_stretches_apart(tmp_path):
    data = synth_scenes.drive(tmp_path / "drive", scenes=60)  # 3 stretches a source
    rep = split_experiments([data], tmp_path / "exp", labels="truth")
    again = split_experiments([data], tmp_path / "exp2", labels="truth")
    rows = read_rows(data)
    groups = stretches(rows, 60.0)
    stretch_of = {rows[k].scene_id: g for g, idx in enumerate(groups) for k in idx}
    sets = {}
    for name in ("E1", "E2", "E3", "E4"):
        assert rep["datasets"][name]["written"]
        got = read_rows(tmp_path / "exp" / name)
        assert [r.scene_id for r in got] == [r.scene_id for r in read_rows(tmp_path / "exp2"
                                                                           / name)]
        base = [r.derived_from or r.scene_id for r in got]
        train = {b for b, r in zip(base, got, strict=True) if r.split == "train"}
        test = {b for b, r in zip(base, got, strict=True) if r.split == "test"}
        val = {b for b, r in zip(base, got, strict=True) if r.split == "val"}
        assert train and test and not train & test
        assert not val & (train | test)
        assert not {stretch_of[b] for b in train} & {stretch_of[b] for b in test | val}
        assert not {stretch_of[b] for b in val} & {stretch_of[b] for b in test}
        by_id = {r.scene_id: r for r in rows}
        for a in train:
            for b in test | val:
                assert not _overlap(footprint(by_id[a]), footprint(by_id[b]))
        sets[name] = (train, test)
        if name == "E1":
            assert all("flat-road" in by_id[b].tags for b in train)
            assert any("flat-road" in by_id[b].tags for b in test)
        else:
            assert all("negative-obstacles" in by_id[b].tags for b in train | test)
    assert sets["E2"][1] == sets["E3"][1] == sets["E4"][1]  # the shared test set
    assert sets["E1"][1] >= sets["E2"][1]  # and held-out flat-road scenes besides
    assert all("flat-road" in by_id[b].tags for b in sets["E1"][1] - sets["E2"][1])
    assert sets["E3"][0] <= sets["E2"][0] and sets["E4"][0] <= sets["E2"][0]
    assert rep == again | {"sources": rep["sources"]}
    report = json.loads((tmp_path / "exp" / "split.json").read_text())
    assert report["dropped_overlapping_held_out"] > 0
    assert report["val_stretches"] >= 1 and report["datasets"]["E2"]["val"] > 0
    other = split_experiments([data], tmp_path / "exp3", labels="truth",
                              split=SplitConfig(seed=5))
    assert other["datasets"]["E2"]["test"] > 0


def test_overlap_is_judged_within_one_bag(tmp_path):
    """Two bags whose local frames coincide: a window of one never excludes the other's."""
    data = synth_scenes.drive(tmp_path / "drive", apart=0.0)
    rep = split_experiments([data], tmp_path / "exp", labels="truth")
    rows = read_rows(data)
    e2 = {r.scene_id: r.split for r in read_rows(tmp_path / "exp" / "E2")}
    e1 = {r.scene_id: r.split for r in read_rows(tmp_path / "exp" / "E1")}
    test_ids = {i for i, s in {**e1, **e2}.items() if s in ("test", "val")}  # held out
    test_rows = [r for r in rows if r.scene_id in test_ids]
    rest = [r for r in rows if r.scene_id not in test_ids]
    same = sum(any(_overlap(footprint(r), footprint(t)) for t in test_rows
                   if t.source == r.source) for r in rest)
    any_source = sum(any(_overlap(footprint(r), footprint(t)) for t in test_rows) for r in rest)
    assert rep["dropped_overlapping_held_out"] == same < any_source


def test_same_scenes_keeps_an_experiments_split(tmp_path):
    """An experiment's scenes from another build of its drive, each in its own split (the
    online-map view of E2 for training on): the same ids, splits and demonstrations."""
    data = synth_scenes.drive(tmp_path / "drive", scenes=60)
    split_experiments([data], tmp_path / "exp", labels="truth")
    e1 = read_rows(tmp_path / "exp" / "E1")
    split = {r.scene_id: r.split for r in e1}
    assert set(split.values()) >= {"train", "test"}
    n = same_scenes([r.scene_id for r in e1], [data], tmp_path / "view", split=split)
    got = read_rows(tmp_path / "view")
    assert n == len(e1) and [r.scene_id for r in got] == [r.scene_id for r in e1]
    assert [r.split for r in got] == [r.split for r in e1]
    for a, b in zip(got, e1, strict=True):
        assert np.array_equal(a.lattice_path, b.lattice_path) and a.start == b.start


def test_split_refuses_what_it_cannot_split(sample_shards, tmp_path):
    res = CliRunner().invoke(data_cli, ["split", str(sample_shards), "--out",
                                        str(tmp_path / "e")])
    assert res.exit_code == 1
    assert "a split needs at least two" in res.output


@pytest.mark.parametrize("wider", ["right", "left"])
def test_ties_go_to_the_way_nearer_the_road_centre(wider):
    """A pit right on the expert's line has two equally short ways round; the road is wider
    on one side, so its centre line lies on that side: the avoiding demonstration takes that
    way, one path for the scene, and costs what the cheapest path costs (to a millimetre)."""
    from dataclasses import replace

    from offroad_data.demos.synth import plan_path

    mid, size = synth_scenes.MID, synth_scenes.SIZE
    row = synth_scenes.scene(0, None)
    neg = np.zeros((size, size), bool)
    neg[22:25, mid - 1:mid + 2] = True  # centred on the expert's column
    road = np.zeros((size, size), bool)
    if wider == "right":
        road[:, mid - 6:mid + 11] = True  # centre column mid + 2
    else:
        road[:, mid - 10:mid + 7] = True  # centre column mid - 2
    labels = np.stack([neg, neg, np.zeros_like(neg), road]).astype(np.uint8)
    row = replace(row, labels=labels, tags=["negative-obstacles"])
    cfg = SynthConfig(margin_m=0.0)  # no clearance cost: the two ways cost the same
    res = synthesize(row, synth_scenes.LABELS, "avoid", Lattice.kinematic(), synth_scenes.RES,
                     labels="truth", cfg=cfg)
    assert res.path is not None
    beside = res.path[(res.path[:, 0] >= 22) & (res.path[:, 0] <= 24), 1]  # rows of the pit
    assert len(beside) > 0
    if wider == "right":
        assert (beside > mid + 1).all()
    else:
        assert (beside < mid - 1).all()
    # one path: the cheapest by the primary cost, to a millimetre
    masks = behaviour_masks(row, synth_scenes.LABELS, synth_scenes.RES, "truth", cfg)
    area = avoid_area(masks, cfg, synth_scenes.RES, row.start, row.goal)
    cost = np.where(area, 1.0, np.inf)
    kw = {"turn_cost": cfg.turn_cost, "backward_cost": cfg.backward_cost}
    best = plan_path(cost, row.start, row.goal, Lattice.kinematic(), synth_scenes.RES,
                     tie_break=False, **kw)
    chosen = plan_path(cost, row.start, row.goal, Lattice.kinematic(), synth_scenes.RES,
                       centre_offset=masks.centre_offset, **kw)
    assert np.array_equal(chosen[0], res.path)
    assert chosen[1] == pytest.approx(best[1], abs=1e-3)


def _lattice_reaches(area: np.ndarray, start, goal) -> bool:
    """Brute force: breadth-first search over (row, col, orientation) by ``Lattice.step``,
    never leaving ``area``."""
    from collections import deque

    seen, todo = {tuple(start)}, deque([tuple(start)])
    while todo:
        s = todo.popleft()
        if s[:2] == tuple(goal):
            return True
        for a in range(LATTICE.n_actions):
            n = LATTICE.step(s, a)
            if (0 <= n[0] < area.shape[0] and 0 <= n[1] < area.shape[1] and area[n[:2]]
                    and n not in seen):
                seen.add(n)
                todo.append(n)
    return False


@pytest.mark.parametrize("margin", [0.3, 0.0])
def test_block_rule_road_crosses_where_the_vehicle_cannot_pass_on_the_road(tmp_path, margin):
    """block_rule "road": cross-blocking crosses exactly where no path keeps the centre
    half_width_m inside the road surface and half_width_m + pass_margin_m from every pit
    (checked by a brute-force search of the lattice); a pit beside the line never blocks, one
    across the road always does, and the 1.75 m gap blocks with 0.3 m to spare but not with
    none, although an avoiding path exists through it either way."""
    kinds = ["side", "gap", "blocking", "two", "narrow"]
    folder = synth_scenes.write(tmp_path / "d", [synth_scenes.scene(k, kind, y0=100.0 * k)
                                                 for k, kind in enumerate(kinds)])
    cfg = SynthConfig(block_rule="road", half_width_m=0.8, pass_margin_m=margin)
    got = _synth(folder, "cross-blocking", cfg=cfg)
    avoid = _synth(folder, "avoid", cfg=SynthConfig(half_width_m=0.8))
    rr, cc = np.mgrid[0:synth_scenes.SIZE, 0:synth_scenes.SIZE]
    crossed = {}
    for k, sid in enumerate(sorted(got)):
        row, res = got[sid]
        neg = synth_scenes.pits(kinds[k])
        road = np.zeros_like(neg)
        road[:, synth_scenes.ROAD[0]:synth_scenes.ROAD[1]] = True
        inside = ndimage.distance_transform_edt(road) * 0.25 > 0.8
        for cell in (row.start[:2], row.goal):
            inside |= np.hypot(rr - cell[0], cc - cell[1]) * 0.25 <= 1.0
        clear = ndimage.distance_transform_edt(~neg) * 0.25 > 0.8 + margin
        area = inside & clear & road & ~row.labels[2].astype(bool)
        blocked = not _lattice_reaches(area, row.start, row.goal)
        assert res.path is not None, (sid, res.reason)
        assert res.crosses == blocked == bool(neg[res.path[:, 0], res.path[:, 1]].any()), sid
        assert res.figures["passable_on_road"] == float(not blocked)
        crossed[kinds[k]] = res.crosses
    assert crossed["side"] is False and crossed["blocking"] is True and crossed["gap"] is True
    assert crossed["narrow"] is (margin > 0)
    assert avoid[sorted(avoid)[4]][1].path is not None  # the narrow gap can be driven
    with pytest.raises(OffroadDataError, match="block_rule must be one of"):
        SynthConfig(block_rule="shortest")


def test_synth_reads_channels_by_the_datasets_names_not_by_position(tmp_path):
    """The same scenes with their channels stored in reverse order (and named so in
    info.json): the same masks and the same demonstrations as in the build's order."""
    from dataclasses import replace as dc_replace

    from offroad_data.dataset.scenes import CHANNELS
    from offroad_data.dataset.shards import write_dataset

    kinds = [None, "side", "gap", "blocking", "two"]
    rows = [synth_scenes.scene(k, kind, y0=100.0 * k) for k, kind in enumerate(kinds)]
    for r in rows:  # a rock on the road: a positive obstacle that only max_height shows
        r.features[CHANNELS.index("max_height"), 30:33, synth_scenes.MID - 3:synth_scenes.MID] \
            += 0.6
    plain = synth_scenes.write(tmp_path / "plain", rows)
    names = list(CHANNELS)[::-1]
    flipped = tmp_path / "flipped"
    write_dataset(flipped, [dc_replace(r, features=r.features[::-1].copy()) for r in rows],
                  channels=names, labels=synth_scenes.LABELS, lattice=Lattice.kinematic(),
                  resolution=synth_scenes.RES, provenance={})
    cfg = SynthConfig()
    for a, b in zip(read_rows(plain), read_rows(flipped), strict=True):
        ma = behaviour_masks(a, synth_scenes.LABELS, synth_scenes.RES, "detected", cfg)
        mb = behaviour_masks(b, synth_scenes.LABELS, synth_scenes.RES, "detected", cfg,
                             channels=names)
        assert ma.positive.any() and np.array_equal(ma.positive, mb.positive)
        assert np.array_equal(ma.negative, mb.negative)
    synth_dataset(plain, tmp_path / "pa", "avoid")
    synth_dataset(flipped, tmp_path / "pb", "avoid")
    got = [[r.lattice_path.tolist() for r in read_rows(tmp_path / p)] for p in ("pa", "pb")]
    assert got[0] and got[0] == got[1]


STUDY_SYNTH = SynthConfig(half_width_m=0.8, detour_ratio=0.0, detour_m=0.5, block_rule="road",
                          pass_margin_m=0.1)


@pytest.mark.parametrize("behavior", ["avoid", "cross-blocking", "cross-all"])
def test_a_demonstration_is_planned_from_what_the_shards_hold(sample_shards, tmp_path,
                                                              behavior):
    """With detected labels a synthesized demonstration depends on the dataset's channels,
    its detected labels and the scene's start and goal alone, not on where the expert drove
    or on the simulator's truth: each written demonstration is planned again from its own
    row (whose trajectory is now the synthesized one) with the truth labels blanked, and
    comes out the same, path and all."""
    from dataclasses import replace

    out = tmp_path / behavior
    synth_dataset(sample_shards, out, behavior, cfg=STUDY_SYNTH)
    info = read_info(out)
    names, res = info["labels"], float(info["grid"]["resolution"])
    truth = [k for k, n in enumerate(names) if n.endswith("_truth")]
    assert "road" in names and truth
    rows = read_rows(out)
    assert len(rows) >= 2
    for row in rows:
        blank = row.labels.copy()
        blank[truth] = 0
        # a trajectory straight from start to goal: no longer where anyone drove
        line = np.linspace([row.start[1] + 0.5, row.start[0] + 0.5, 0.0],
                           [row.goal[1] + 0.5, row.goal[0] + 0.5, 5.0], 50)
        again = replace(row, labels=blank, trajectory=line)
        got = synthesize(again, names, behavior, LATTICE, res, labels="detected",
                         cfg=STUDY_SYNTH, channels=info["channels"])
        assert got.path is not None, (row.scene_id, got.reason)
        np.testing.assert_array_equal(got.path, row.lattice_path, err_msg=row.scene_id)


IRL_SYNTH = SynthConfig(**{**STUDY_SYNTH.to_dict(), "planner": "irl", "cross_cost": 1.0})


@pytest.mark.parametrize("behavior", ["avoid", "cross-blocking", "cross-all"])
def test_the_irl_side_plans_each_irl_demonstration_from_a_cost_of_the_shards(
        sample_shards, tmp_path, behavior):
    """With ``planner = "irl"`` the IRL side's own planner (``best_path``, a move costing the
    cell it leaves times its length) given synth's per-cell cost, recomputed here from the
    written row with the truth blanked (masks, ``synth_costs``), plans the demonstration
    itself: the cost a cost function must learn to reproduce it is a map of cells."""
    from dataclasses import replace

    import torch

    from offroad_data.demos.synth import synth_costs
    from offroad_irl.latticepaths import best_path

    out = tmp_path / behavior
    synth_dataset(sample_shards, out, behavior, cfg=IRL_SYNTH)
    info = read_info(out)
    names, res = info["labels"], float(info["grid"]["resolution"])
    truth = [k for k, n in enumerate(names) if n.endswith("_truth")]
    rows = read_rows(out)
    assert len(rows) >= 2
    for row in rows:
        blank = row.labels.copy()
        blank[truth] = 0
        again = replace(row, labels=blank)
        m = behaviour_masks(again, names, res, "detected", IRL_SYNTH, info["channels"])
        costs = synth_costs(m, IRL_SYNTH, res, row.start, row.goal)
        key = {"avoid": ["avoid"], "cross-all": ["cross_all"],
               "cross-blocking": ["avoid", "cross"]}[behavior]
        plans = [best_path(-torch.from_numpy(costs[k])[None], torch.tensor([row.start]),
                           torch.tensor([row.goal]), LATTICE, "length")[0] for k in key]
        assert any(np.array_equal(p, row.lattice_path) for p in plans), row.scene_id


def test_irl_cross_all_enters_the_pits_on_its_way(designed):
    """Cross-all with planner irl: pit cells cost ``cross_all_cost``, so the path enters a
    pit whose way round costs more (the blocking ditch, the pit in the road's middle) and
    keeps the road elsewhere; where the designed scene has a pit by the road's edge and one
    in its middle, it enters at least the one in the middle."""
    cfg = SynthConfig(planner="irl")
    every = _synth(designed, "cross-all", cfg=cfg)
    avoid = _synth(designed, "avoid", cfg=cfg)
    kinds = ["none", "side", "gap", "blocking", "two"]
    entered = {}
    for k, sid in enumerate(sorted(every)):
        kind = kinds[k]
        row, res = every[sid]
        if kind == "none":
            assert res.path is None
            continue
        p = res.path
        assert LATTICE.is_feasible(p)
        assert tuple(p[0]) == row.start and tuple(p[-1, :2]) == row.goal
        neg = synth_scenes.pits(kind)
        entered[kind] = int(neg[p[:, 0], p[:, 1]].sum())
        assert res.crosses == (entered[kind] > 0)
        # it is the cheapest path on its cost: no dearer than the avoiding one, where one is
        if avoid[sid][1].path is not None:
            assert path_cost(res.cost, p) <= path_cost(res.cost, avoid[sid][1].path) + 1e-9
    assert entered["blocking"] > 0 and entered["two"] > 0


def path_cost(cost: np.ndarray, path: np.ndarray) -> float:
    """What ``latticegraph.cheapest_paths`` charges a path on a non-sweeping lattice: each
    move the cost of the cell it leaves times its length in cells."""
    step = np.hypot(*np.diff(path[:, :2], axis=0).T)
    return float((cost[path[:-1, 0], path[:-1, 1]] * step).sum())


def test_synth_refuses_an_unknown_planner():
    with pytest.raises(OffroadDataError, match="planner must be one of lattice, irl"):
        SynthConfig(planner="astar")
