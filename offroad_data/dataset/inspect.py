"""Inspect and validate scene datasets, and find one scene's demonstrations across them."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from offroad_data.choices import SCENE_BEHAVIORS
from offroad_data.dataset.shards import (
    SceneRow,
    check_shard_file,
    read_info,
    read_rows,
    read_scenes,
    tensor_numpy,
)
from offroad_data.errors import OffroadDataError
from offroad_data.lattice import Lattice


def dataset_summary(folder: Path) -> dict[str, Any]:
    """Counts by behaviour, tag and split; channel ranges; quality figures; path lengths."""
    info = read_info(folder)
    table = read_scenes(folder)
    feats = tensor_numpy(table, "features")
    channels = {}
    for i, c in enumerate(info["channels"]):
        v = feats[:, i]
        channels[c] = {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean())}
    quality = table.column("quality").to_pylist()
    qsum = {k: float(np.nanmedian([q[k] for q in quality])) for k in quality[0]} if quality else {}
    lengths = [q["trajectory_length_m"] for q in quality]
    return {"folder": str(folder), "scenes": table.num_rows, "counts": info["counts"],
            "grid": info["grid"], "labels": info["labels"], "lattice": info["lattice"]["name"],
            "channels": channels, "quality_median": qsum,
            "trajectory_length_m": {"min": min(lengths), "max": max(lengths)} if lengths else {}}


def format_dataset_summary(s: dict[str, Any]) -> str:
    c = s["counts"]
    lines = [f"dataset   {s['folder']}: {s['scenes']} scenes of {s['grid']['height']} x "
             f"{s['grid']['width']} cells at {s['grid']['resolution']} m, lattice {s['lattice']}",
             f"behaviour {c['by_behavior']}", f"tags      {c['by_tag']}",
             f"split     {c['by_split']}", f"labels    {', '.join(s['labels']) or 'none'}", "",
             f"{'channel':<14}{'min':>10}{'max':>10}{'mean':>10}"]
    for name, r in s["channels"].items():
        lines.append(f"{name:<14}{r['min']:>10.3f}{r['max']:>10.3f}{r['mean']:>10.3f}")
    lines.append("")
    lines.append("quality (median): " + ", ".join(f"{k} {v:.3f}"
                                                  for k, v in s["quality_median"].items()))
    if s["trajectory_length_m"]:
        t = s["trajectory_length_m"]
        lines.append(f"trajectory length: {t['min']:.1f} to {t['max']:.1f} m")
    return "\n".join(lines)


def validate_dataset(folder: Path) -> str:
    """Every check a reader relies on; raises OffroadDataError at the first failure."""
    folder = Path(folder)
    info = read_info(folder)  # checks stats.json too (read_stats)
    for shard in info["shards"]:
        path = check_shard_file(folder / shard["file"])
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if digest != shard["sha256"]:
            raise OffroadDataError(f"{path}: sha256 differs from info.json: the shard changed")
    table = read_scenes(folder)
    lattice = Lattice.from_dict(info["lattice"])
    if table.num_rows != info["counts"]["scenes"]:
        raise OffroadDataError(f"{folder}: {table.num_rows} rows, info.json says "
                               f"{info['counts']['scenes']}")
    ids = table.column("scene_id").to_pylist()
    if len(set(ids)) != len(ids):
        raise OffroadDataError(f"{folder}: scene ids repeat")
    size = info["grid"]["height"]
    for rec in table.select(["scene_id", "lattice_path", "start", "goal"]).to_pylist():
        path = np.array([[s["row"], s["col"], s["orientation"]] for s in rec["lattice_path"]])
        where = f"{folder} scene {rec['scene_id']}"
        if len(path) == 0 or not lattice.is_feasible(path):
            raise OffroadDataError(f"{where}: its lattice path is not feasible on the lattice")
        if (path[:, :2] < 0).any() or (path[:, :2] >= size).any():
            raise OffroadDataError(f"{where}: its lattice path leaves the grid")
        if tuple(path[0]) != (rec["start"]["row"], rec["start"]["col"],
                              rec["start"]["orientation"]):
            raise OffroadDataError(f"{where}: start is not the first lattice state")
        if tuple(path[-1, :2]) != (rec["goal"]["row"], rec["goal"]["col"]):
            raise OffroadDataError(f"{where}: goal is not the last lattice cell")
    feats = tensor_numpy(table, "features")
    if not np.isfinite(feats).all():
        raise OffroadDataError(f"{folder}: features hold NaN or inf")
    return (f"{folder}: valid: {table.num_rows} scenes in {len(info['shards'])} shard(s), "
            f"{len(info['channels'])} channels, {len(info['labels'])} labels, lattice "
            f"{lattice.name}")


def behaviour_summary(folders: list[Path], scene_id: str) -> list[dict[str, Any]]:
    """One scene's demonstrations across datasets: length, steering, obstacle cells crossed."""
    out = []
    for folder, row in behaviours_of(folders, scene_id):
        info = read_info(Path(folder))
        lattice = Lattice.from_dict(info["lattice"])
        path = row.lattice_path
        steps = [(int(a[2]), int(b[2])) for a, b in zip(path[:-1], path[1:], strict=True)]
        d = np.diff(path[:, :2], axis=0)
        rec = {"dataset": folder, "scene": row.scene_id, "behavior": row.behavior,
               "length_m": float(np.hypot(d[:, 0], d[:, 1]).sum() * info["grid"]["resolution"]),
               "steering_actions": sum(a != b for a, b in steps),
               "feasible": bool(lattice.is_feasible(path))}
        for k, name in enumerate(info["labels"]):
            if name.startswith("negative_obstacle"):
                rec[f"cells_in_{name}"] = int(row.labels[k][path[:, 0], path[:, 1]].sum())
        out.append(rec)
    return out


def format_behaviour_summary(recs: list[dict[str, Any]]) -> str:
    extra = [k for k in recs[0] if k.startswith("cells_in_")]
    lines = [f"{'behaviour':<16}{'scene':<36}{'length m':>9}{'steers':>8}"
             + "".join(f"{k[len('cells_in_'):]:>26}" for k in extra)]
    for r in recs:
        lines.append(f"{r['behavior']:<16}{r['scene'][:35]:<36}{r['length_m']:>9.1f}"
                     f"{r['steering_actions']:>8}" + "".join(f"{r.get(k, '-'):>26}"
                                                            for k in extra))
    lines.append("steers: steering actions on the lattice path; last columns: path cells inside "
                 "each negative-obstacle mask")
    return "\n".join(lines)


def behaviours_of(folders: list[str | Path], scene_id: str) -> list[tuple[str, SceneRow]]:
    """(folder, row) of the scene, the scene it derives from and every scene derived from
    that one, across the datasets: one source scene's demonstrations of every behaviour."""
    rows = [(str(f), r) for f in map(Path, folders) for r in read_rows(f)]
    target = next((r for _, r in rows if r.scene_id == scene_id), None)
    if target is None:
        raise OffroadDataError(f"no scene {scene_id!r} in {', '.join(map(str, folders))}")
    root = target.derived_from or target.scene_id
    found: dict[str, tuple[str, SceneRow]] = {}
    for f, r in rows:
        if root in (r.scene_id, r.derived_from):
            found.setdefault(r.scene_id, (f, r))
    order = {b: k for k, b in enumerate(SCENE_BEHAVIORS)}
    return sorted(found.values(), key=lambda fr: (order.get(fr[1].behavior, len(order)),
                                                  fr[1].scene_id))
