"""``offroad-irl experiment``: the paper's study end to end, resumable, stage by stage.

Stages, each skipped when its output is complete (so a killed run resumes):

1. drives: simulate each configured drive (flat-road and negative-obstacles scenarios over
   seeds), build its dataset, then delete the bag and its truth (disk stays bounded: one
   bag at a time);
2. split: E1-E4 (``offroad-data split``) with E3 and E4 synthesized;
3. train: F_onroad, F_avoid-obs, F_cross-obs1, F_cross-obs2 (E1-E4) with each model
   (the kinematic method and the Wulfmeier baseline); a run resumes from its checkpoint;
4. eval: each run on its own experiment's test split, and the four kinematic cost functions
   on the shared negative-obstacle test scenes (crossings, obstacle cost);
5. report: ``results.md`` and its figures (``offroad_irl.report``).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from offroad_data.atomic import atomic_write, locked
from offroad_data.choices import LABEL_SOURCES, MAP_MODES
from offroad_data.config import check_sections, from_dict, read_toml, to_dict
from offroad_data.errors import OffroadDataError
from offroad_irl import __version__
from offroad_irl.choices import DEVICES, EXPERIMENTS, MODELS, ONLINE_TEST, check_choice
from offroad_irl.errors import OffroadIrlError


@dataclass(frozen=True)
class StudyConfig:
    """The ``[study]`` section (``[quick]`` overrides it with ``--quick``)."""

    flat_seeds: list[int] = field(default_factory=lambda: [101, 102])
    negative_seeds: list[int] = field(default_factory=lambda: [201, 202, 203])
    duration: float = 120.0  # seconds of each drive
    scan_rate: float = 2.0  # LiDAR sweeps a second written to the bags
    models: list[str] = field(default_factory=lambda: ["kinematic", "wulfmeier"])
    labels: str = "detected"  # obstacle masks for synth: detected or truth
    # Training data hold what the expert reacted to: the map of the whole pass through each
    # window ("full"); "online" (the map on entering) is built besides for the comparison of
    # the two views on the shared test scenes when online_view is true.
    map_mode: str = "full"
    online_view: bool = True
    seeds: list[int] = field(default_factory=lambda: [0])  # training seeds of every run
    min_train_scenes: int = 320  # reported against; the paper's count
    figure_scenes: int = 3
    jobs: int = 1  # drives, trainings or evaluations at a time, each in a process of its own
    # where training and evaluation run: "auto" (CUDA where torch finds a device), "cpu",
    # "cuda"; the drives are built on the CPU whichever it is
    device: str = "auto"

    def __post_init__(self) -> None:
        bad = [m for m in self.models if m not in MODELS]
        if bad or not self.models:
            raise OffroadIrlError(f"models must be some of {', '.join(MODELS)}, got "
                                  f"{self.models}")
        check_choice("labels", self.labels, LABEL_SOURCES)
        check_choice("map_mode", self.map_mode, MAP_MODES)
        if not self.flat_seeds and not self.negative_seeds:
            raise OffroadIrlError("flat_seeds and negative_seeds are both empty: no drive")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise OffroadIrlError(f"seeds must be distinct and at least one, got {self.seeds}")
        if self.jobs < 1:
            raise OffroadIrlError(f"jobs must be at least 1, got {self.jobs}")
        check_choice("device", self.device, DEVICES)
        if self.device == "cuda":  # say so now, not after the drives are built
            from offroad_irl.trainconfig import resolve_device

            resolve_device("cuda")
        if not (self.duration > 0 and self.scan_rate > 0 and self.figure_scenes >= 0):
            raise OffroadIrlError("duration and scan_rate must be > 0, figure_scenes >= 0")


@dataclass(frozen=True)
class EvalConfig:
    """The ``[eval]`` section."""

    samples: int = 30  # paths sampled per scene

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise OffroadIrlError(f"samples must be at least 1, got {self.samples}")


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_study(path: str | Path, quick: bool) -> dict[str, Any]:
    """Every section of a study file, checked by the one config loader: ``study``,
    ``split``, ``synth``, ``train`` and ``eval`` as their config records, ``simulate`` as the
    table each drive's simulator config starts from (checked once here); ``[quick]`` merged
    over the rest when ``quick``."""
    from offroad_data.demos.split import SplitConfig
    from offroad_data.demos.synth import SynthConfig
    from offroad_data.sim.config import SimConfig
    from offroad_irl.trainconfig import TrainConfig

    doc = read_toml(path, error=OffroadIrlError)
    check_sections(doc, str(path), error=OffroadIrlError)
    quick_part = doc.pop("quick", {})
    if quick:
        check_sections(quick_part, f"{path} [quick]", error=OffroadIrlError)
        doc = _merge(doc, quick_part)
    sections = {"study": StudyConfig, "split": SplitConfig, "synth": SynthConfig,
                "train": TrainConfig, "eval": EvalConfig}
    out: dict[str, Any] = {name: from_dict(cls, doc.get(name, {}), where=str(path),
                                           section=name, error=OffroadIrlError)
                           for name, cls in sections.items()}
    out["simulate"] = dict(doc.get("simulate", {}))
    try:
        SimConfig.from_dict(out["simulate"], where=f"{path} [simulate]")
    except OffroadDataError as err:
        raise OffroadIrlError(str(err)) from err
    if "build" in doc:
        raise OffroadIrlError(f"{path}: [build] is not used by the study (its drives are built "
                              "with the defaults)")
    return out


def study_dict(doc: dict[str, Any]) -> dict[str, Any]:
    """Plain-JSON form of a loaded study (written into study.json, compared on resume)."""
    return {k: v if isinstance(v, dict) else to_dict(v) for k, v in doc.items()}


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _drives(study: StudyConfig) -> list[tuple[str, str, int]]:
    return ([(f"flat-{s}", "flat-road", s) for s in study.flat_seeds]
            + [(f"neg-{s}", "negative-obstacles", s) for s in study.negative_seeds])


def _one_drive(sim: dict[str, Any], study: StudyConfig, work: Path, name: str,
               scenario: str, seed: int) -> None:
    """Simulate one drive and build its views; the bag and its truth are deleted after."""
    from offroad_data.dataset.build import BuildConfig, build_views
    from offroad_data.dataset.scenes import SceneConfig
    from offroad_data.groundtruth import truth_dir_for
    from offroad_data.sim.config import SimConfig
    from offroad_data.sim.simulate import simulate

    _log(f"drive {name}: simulate {study.duration:g} s ({scenario}, seed {seed})")
    cfg = SimConfig.from_dict(_merge(sim, {
        "seed": seed, "scenario": scenario, "duration": study.duration,
        "scan_rate": study.scan_rate, "format": "ros1", "compression": "none"}))
    bag = work / "bags" / f"{name}.bag"
    bag.parent.mkdir(parents=True, exist_ok=True)
    simulate(cfg, bag, overwrite=True, progress=False)
    views = _views(study, work, name)
    _log(f"drive {name}: build ({', '.join(mode for _, mode in views)} map; mapped once)")
    summaries = build_views(bag, [(folder, BuildConfig(scenes=SceneConfig(map_mode=mode)))
                                  for folder, mode in views], overwrite=True)
    for (_, mode), summary in zip(views, summaries, strict=True):
        _log(f"drive {name}: {mode} map: {summary.scenes} scenes {summary.by_tag}")
    bag.unlink()
    shutil.rmtree(truth_dir_for(bag), ignore_errors=True)


def _views(study: StudyConfig, work: Path, name: str) -> list[tuple[Path, str]]:
    """The datasets one drive is built into, with their map modes."""
    views = [(work / "shards" / name, study.map_mode)]
    if study.online_view and study.map_mode != "online":  # (any drive's scenes can be
        views.append((work / "shards-online" / name, "online"))  # tagged negative-obstacles)
    return views


def _pool(jobs: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))


def stage_drives(doc: dict[str, Any], work: Path) -> list[Path]:
    """Simulate and build every drive not built yet (its online view too, where asked),
    ``[study] jobs`` drives at a time (each in a process of its own); returns the
    datasets. A drive's dataset is only complete with its info.json, written last, so a
    drive killed half-way is done again."""
    study: StudyConfig = doc["study"]
    todo = [d for d in _drives(study)
            if not all((f / "info.json").exists() for f, _ in _views(study, work, d[0]))]
    if study.jobs == 1 or len(todo) < 2:
        for name, scenario, seed in todo:
            _one_drive(doc["simulate"], study, work, name, scenario, seed)
    else:
        with _pool(min(study.jobs, len(todo))) as pool:
            done = [pool.submit(_one_drive, doc["simulate"], study, work, *d) for d in todo]
            for f in done:
                f.result()  # the first drive that failed raises its error here
    return [work / "shards" / name for name, _, _ in _drives(study)]


def stage_split(doc: dict[str, Any], datasets: list[Path], work: Path) -> Path:
    from offroad_data.dataset.shards import read_rows
    from offroad_data.demos.split import same_scenes, split_experiments

    exp = work / "experiments"
    online = sorted((work / "shards-online").glob("*/info.json"))
    # done when split.json is there, and the online view of the test scenes where asked
    # (a split killed after split.json but before that is done again)
    if (exp / "split.json").exists() and (not online or not (exp / "E2").exists()
                                          or (exp / ONLINE_TEST / "info.json").exists()):
        return exp
    _log("split into E1-E4, synthesize E3 (cross-blocking) and E4 (cross-all)")
    rep = split_experiments(datasets, exp, split=doc["split"], synth=doc["synth"],
                            labels=doc["study"].labels, overwrite=True)
    for name, c in rep["datasets"].items():
        _log(f"  {name}: train {c['train']}, val {c['val']}, test {c['test']}")
    if online and (exp / "E2" / "info.json").exists():
        ids = [r.scene_id for r in read_rows(exp / "E2") if r.split == "test"]
        n = same_scenes(ids, [p.parent for p in online], exp / ONLINE_TEST, overwrite=True,
                        provenance={"view": "online", "of": "the shared test scenes of E2"})
        _log(f"  {ONLINE_TEST}: the {n} shared test scenes with the online map")
    return exp


def run_key(name: str, model: str, seed: int) -> str:
    """The run folder's name of one experiment, model and training seed."""
    return f"{name}-{model}-s{seed}"


def _threads(jobs: int) -> None:
    """In a worker of a pool of ``jobs``: torch's threads, so that the workers together use
    the machine's cores and do not fight over them (which slows torch down many times)."""
    import os

    import torch

    torch.set_num_threads(max(1, (os.cpu_count() or 1) // jobs))


def _train_one(what: str, exp: Path, run: Path, cfg: Any, resume: bool, device: str,
               jobs: int) -> tuple[dict, float]:
    """One training run (in a worker process where ``jobs`` > 1: no progress bar then)."""
    from offroad_irl.train import train

    _log(what)
    if jobs > 1:
        _threads(jobs)
    t = time.perf_counter()
    last = train([exp], run, cfg, resume=resume, overwrite=not resume, progress=jobs == 1,
                 device=device)
    return last, time.perf_counter() - t


def stage_train(doc: dict[str, Any], exp: Path, work: Path) -> dict[str, Path]:
    """Train every experiment's cost function with each model and seed not trained yet,
    ``[study] jobs`` runs at a time; returns the run folders by ``run_key``."""
    from offroad_irl.checkpoints import CHECKPOINT, load_checkpoint

    study: StudyConfig = doc["study"]
    runs, todo = {}, []
    for name in EXPERIMENTS:
        if not (exp / name / "info.json").exists():
            _log(f"no {name} dataset (split wrote none: no training scene); not trained")
            continue
        for model in study.models:
            for seed in study.seeds:
                key = run_key(name, model, seed)
                run = work / "runs" / key
                runs[key] = run
                cfg = replace(doc["train"], model=model, seed=seed)
                resume = (run / CHECKPOINT).exists()
                if resume and load_checkpoint(run)["step"] >= cfg.iterations:
                    continue
                what = (f"train {EXPERIMENTS[name]} ({name}, {model}, seed {seed}): "
                        f"{cfg.iterations} steps" + (" (resumed)" if resume else ""))
                todo.append((what, exp / name, run, cfg, resume, study.device))

    def done(what: str, last: dict, took: float) -> None:
        _log(f"  {what}: done in {took:.0f} s: loss {last.get('loss', 0):.2f}, val HD "
             f"{last.get('val_hd_cells', float('nan')):.2f} cells")

    jobs = min(study.jobs, len(todo))
    if jobs <= 1:
        for task in todo:
            done(task[0], *_train_one(*task, 1))
        return runs
    from concurrent.futures import as_completed

    _log(f"training {len(todo)} runs, {jobs} at a time")
    with _pool(jobs) as pool:
        futures = {pool.submit(_train_one, *task, jobs): task[0] for task in todo}
        for f in as_completed(futures):
            done(futures[f], *f.result())
    return runs


def _chosen(run: Path) -> Path:
    """The checkpoint to evaluate: the one the validation curve picked, else the last."""
    from offroad_irl.checkpoints import BEST

    return run / BEST if (run / BEST).exists() else run


def _measure(kind: str, ck: Path, data: Path, samples: int, device: str) -> dict[str, Any]:
    """One measurement of a checkpoint on a dataset's test split."""
    from offroad_irl import evaluate as ev_mod

    if kind == "costs":
        return ev_mod.obstacle_costs(ck, [data], split="test", device=device)
    return ev_mod.evaluate(ck, [data], split="test", samples=samples, device=device)


def _measure_kept(kind: str, ck: Path, data: Path, samples: int, device: str, kept: Path,
                  stamp: list, jobs: int) -> str | None:
    """``_measure`` in a worker process, kept in the eval cache; an error that says what
    could not be measured is returned (and said again by the pass that collects)."""
    _threads(jobs)
    try:
        got = _measure(kind, ck, data, samples, device)
    except OffroadIrlError as err:
        return str(err)
    atomic_write(kept, json.dumps({"measured": stamp, "result": got}) + "\n")
    return None


@dataclass(frozen=True)
class _Measurement:
    """One measurement of the evaluation: a run's checkpoint on a dataset (``kind``
    "evaluate" or "costs"), kept in the eval cache as ``kept`` for ``stamp`` (the
    checkpoint's, the data's and the toolkit's: what was measured)."""

    kind: str
    ck: Path
    data: Path
    kept: Path
    stamp: list


def _measurement(kind: str, run: Path, data: Path, cache: Path, what: str) -> _Measurement:
    ck = _chosen(run)
    ck_file = ck if ck.is_file() else ck / "checkpoint.pt"
    stamp = [ck_file.stat().st_mtime_ns if ck_file.exists() else None,
             (data / "info.json").stat().st_mtime_ns if (data / "info.json").exists() else None,
             __version__]
    return _Measurement(kind, ck, data, cache / (what.replace(" ", "_") + ".json"), stamp)


def _eval_list(doc: dict[str, Any], exp: Path, runs: dict[str, Path], cache: Path
               ) -> tuple[dict[str, _Measurement], list[tuple[str, str, str, tuple[str, ...]]]]:
    """What the evaluation measures (by name, in the order it measures them) and where each
    result goes: (seed, section, key, the measurements it is made of). A section "own"
    entry is one run's evaluation on its own test split; a "shared" or "shared_online" one
    is a kinematic run's evaluation and its costs on the shared test scenes (on E2's own
    test split, the evaluation is the one of the run's own test: the same checkpoint,
    scenes and sampling seed)."""
    todo: dict[str, _Measurement] = {}
    slots: list[tuple[str, str, str, tuple[str, ...]]] = []

    def need(what: str, kind: str, run: Path, data: Path) -> str:
        todo.setdefault(what, _measurement(kind, run, data, cache, what))
        return what

    for seed in doc["study"].seeds:
        for name in EXPERIMENTS:
            for model in doc["study"].models:
                key = run_key(name, model, seed)
                if key in runs:
                    slots.append((str(seed), "own", f"{name}-{model}",
                                  (need(key, "evaluate", runs[key], exp / name),)))
            key = run_key(name, "kinematic", seed)
            if key not in runs or not (exp / "E2" / "info.json").exists():
                continue
            online = exp / ONLINE_TEST
            views = [("shared", exp / "E2")]
            if name in ("E2", "E4") and (online / "info.json").exists():
                views.append(("shared_online", online))
            run = runs[key]
            for section, data in views:
                ev = (key if section == "shared" and name == "E2" else
                      need(f"shared {run.name} on {data.name}", "evaluate", run, data))
                costs = need(f"costs {run.name} on {data.name}", "costs", run, data)
                slots.append((str(seed), section, f"{name}-kinematic", (ev, costs)))
    return todo, slots


def _kept(m: _Measurement) -> dict[str, Any] | None:
    """A measurement's result from the eval cache, where it was made of what is there now."""
    if m.kept.exists():
        old = json.loads(m.kept.read_text())
        if old.get("measured") == m.stamp:
            return old["result"]
    return None


def _run_measurements(todo: dict[str, _Measurement], samples: int, device: str, jobs: int
                      ) -> tuple[dict[str, Any], dict[str, str]]:
    """Every measurement's result (from the cache, else made and kept), and the errors of
    those that could not be made. With ``jobs`` > 1 the ones not kept yet are made that many
    at a time in worker processes first; whatever is still missing then (a worker's error)
    is made here, one at a time, and said."""
    missing = {what: m for what, m in todo.items() if _kept(m) is None}
    if jobs > 1 and missing:
        from concurrent.futures import as_completed

        n = min(jobs, len(missing))
        _log(f"evaluating {len(missing)} measurements, {n} at a time")
        with _pool(n) as pool:
            futures = {pool.submit(_measure_kept, m.kind, m.ck, m.data, samples, device,
                                   m.kept, m.stamp, n): what for what, m in missing.items()}
            for f in as_completed(futures):
                err = f.result()
                _log(f"  {futures[f]}" + (f": not measured: {err}" if err else ""))
    results: dict[str, Any] = {}
    errors: dict[str, str] = {}
    for what, m in todo.items():
        got = _kept(m)
        if got is None:
            _log(f"eval {what}")
            try:
                got = _measure(m.kind, m.ck, m.data, samples, device)
            except OffroadIrlError as err:  # say what could not be measured, and go on
                _log(f"  {what}: not measured: {err}")
                errors[what] = str(err)
                continue
            atomic_write(m.kept, json.dumps({"measured": m.stamp, "result": got}) + "\n")
        results[what] = got
    return results, errors


def _assemble(doc: dict[str, Any], slots: list[tuple[str, str, str, tuple[str, ...]]],
              results: dict[str, Any], errors: dict[str, str]) -> dict[str, Any]:
    """eval.json's content: by seed, each section's entries whose measurements were made."""
    res: dict[str, Any] = {"by_seed": {str(seed): {"own": {}, "shared": {},
                                                   "shared_online": {}}
                                       for seed in doc["study"].seeds}}
    for seed, section, key, parts in slots:
        got = [results.get(what) for what in parts]
        if any(g is None for g in got):
            continue
        res["by_seed"][seed][section][key] = (got[0] if section == "own" else
                                              {"summary": got[0]["summary"],
                                               "costs": got[1]})
    if errors:
        res["not_measured"] = errors
    return res


def stage_eval(doc: dict[str, Any], exp: Path, runs: dict[str, Path], work: Path
               ) -> dict[str, Any]:
    """Every run on its experiment's test split; the kinematic runs also on the shared
    negative-obstacle test scenes (both map views); by seed (``by_seed``). Each measurement
    is kept in ``work/eval/`` as it is made, for the checkpoint it measured, so that a study
    killed while evaluating goes on from the next one. The steps: list the measurements
    (``_eval_list``), make those not kept yet (``_run_measurements``: ``[study] jobs`` at a
    time), assemble eval.json (``_assemble``)."""
    path = work / "eval.json"
    if path.exists():
        return json.loads(path.read_text())
    cache = work / "eval"
    cache.mkdir(exist_ok=True)
    todo, slots = _eval_list(doc, exp, runs, cache)
    results, errors = _run_measurements(todo, doc["eval"].samples, doc["study"].device,
                                        doc["study"].jobs)
    res = _assemble(doc, slots, results, errors)
    atomic_write(path, json.dumps(res, indent=2) + "\n")
    return res


def same_study(old: dict[str, Any], new: dict[str, Any]) -> bool:
    """Whether a stored study (study.json's doc) is the config loaded now: equal, but for
    keys that a newer toolkit added since and that hold their default here (so a study
    resumes across such an upgrade, and no other change slips through), and for
    ``SPEED_KEYS``, which change how fast a study runs, not what it measures."""
    if set(old) != set(new):
        return False
    return all(same_section(name, old[name], part) for name, part in new.items())


def same_section(name: str, was: dict[str, Any], part: dict[str, Any]) -> bool:
    """One section of ``same_study``: equal but for newer keys at their defaults and for
    ``SPEED_KEYS``."""
    from offroad_data.demos.split import SplitConfig
    from offroad_data.demos.synth import SynthConfig
    from offroad_irl.trainconfig import TrainConfig

    classes = {"study": StudyConfig, "split": SplitConfig, "synth": SynthConfig,
               "train": TrainConfig, "eval": EvalConfig}
    if name not in classes:
        return was == part
    default = to_dict(classes[name]())
    if set(was) - set(part):
        return False
    return not any(was[k] != v if k in was else v != default.get(k) for k, v in part.items()
                   if (name, k) not in SPEED_KEYS)


# (section, key) that change how fast a study runs, not its figures (a GPU's float32 sums
# differ from the CPU's at rounding, far inside the spread over seeds)
SPEED_KEYS = {("study", "jobs"), ("study", "device")}
DATA_KEYS = ("flat_seeds", "negative_seeds", "duration", "scan_rate", "labels", "map_mode",
             "online_view")  # the [study] keys that make the drives' data


def _data_of(doc: dict[str, Any], data_from: Path) -> tuple[list[Path], Path]:
    """The datasets and experiment folder of another study's output, checked: it must have
    been made from the same drives, split and synth config and be complete."""
    stamp = data_from / "study.json"
    if not stamp.exists():
        raise OffroadIrlError(f"--data-from {data_from}: no study.json (not a study's --out)")
    theirs = json.loads(stamp.read_text())["doc"]
    mine = study_dict(doc)
    for section in ("simulate", "split", "synth"):
        if section not in theirs or not same_section(section, theirs[section], mine[section]):
            raise OffroadIrlError(f"--data-from {data_from}: its [{section}] differs from "
                                  f"this config's; its data are not this study's")
    for key in DATA_KEYS:
        if theirs["study"].get(key) != mine["study"][key]:
            raise OffroadIrlError(f"--data-from {data_from}: its [study] {key} "
                                  f"({theirs['study'].get(key)!r}) differs from this config's "
                                  f"({mine['study'][key]!r})")
    exp = data_from / "experiments"
    datasets = [data_from / "shards" / name for name, _, _ in _drives(doc["study"])]
    missing = [d for d in datasets if not (d / "info.json").exists()]
    online = doc["study"].online_view and doc["study"].map_mode != "online"
    if not missing and online and (exp / "E2").exists() \
            and not (exp / ONLINE_TEST / "info.json").exists():
        missing = [exp / ONLINE_TEST]
    if missing or not (exp / "split.json").exists():
        raise OffroadIrlError(f"--data-from {data_from}: its drives or split are not done "
                              f"({missing[0] if missing else exp / 'split.json'}); run that "
                              "study first")
    return datasets, exp


def stage_models(doc: dict[str, Any], runs: dict[str, Path], work: Path) -> list[Path]:
    """The cost functions to ship: each experiment's kinematic run of the first seed,
    exported (``offroad-irl export``: best.pt without the optimizer state) into
    ``work/models/<cost function>``, ready for ``offroad-irl plan``."""
    from offroad_irl.checkpoints import export_model

    first = doc["study"].seeds[0]
    out = []
    for name, fn in EXPERIMENTS.items():
        key = run_key(name, "kinematic", first)
        if key in runs and (runs[key] / "checkpoint.pt").exists():
            export_model(runs[key], work / "models" / fn, overwrite=True)
            out.append(work / "models" / fn)
    if out:
        _log(f"models: {', '.join(p.name for p in out)} in {work / 'models'}")
    return out


def run_study(config: str | Path, out: str | Path, *, quick: bool = False,
              data_from: str | Path | None = None) -> Path:
    """Run (or resume) the whole study into ``out``; returns results.md. With ``data_from``
    (another study's output, of the same drives, split and synth config), its datasets are
    used as they are and only training, evaluation and the report are this study's (an
    ablation of the training config on the same data)."""
    doc = load_study(config, quick)
    out = Path(out)
    with locked(out):  # one study writes a folder at a time
        return _run_study(doc, config, out, quick=quick, data_from=data_from)


def study_provenance(config: str | Path, data_from: str | Path | None = None
                     ) -> dict[str, Any]:
    """What the figures of results.json come from: the config file's sha256, the git commit
    of the toolkit's checkout (and whether it had uncommitted changes; None outside a git
    checkout) and the versions of the packages the figures depend on."""
    import hashlib
    import platform
    import subprocess
    from importlib import metadata

    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str | None:
        try:
            got = subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                                 text=True, timeout=30, check=True)
        except (OSError, subprocess.SubprocessError):
            return None
        return got.stdout.strip()

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    versions = {"python": platform.python_version(), "offroad-irl": __version__}
    for name in ("numpy", "torch", "open3d", "scipy", "pyarrow"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"config": str(config),
            "config_sha256": hashlib.sha256(Path(config).read_bytes()).hexdigest(),
            "git_commit": commit, "git_dirty": bool(status) if commit else None,
            "data_from": str(data_from) if data_from is not None else None,
            "versions": versions}


def _run_study(doc: dict[str, Any], config: str | Path, out: Path, *, quick: bool,
               data_from: str | Path | None) -> Path:
    from offroad_irl.report import record_stage, results_table, stage_timing, write_report

    out.mkdir(parents=True, exist_ok=True)
    stamp = out / "study.json"
    meta = {"config": str(config), "quick": quick, "doc": study_dict(doc),
            "data_from": str(data_from) if data_from is not None else None}
    if stamp.exists():
        old = json.loads(stamp.read_text())
        if not same_study(old["doc"], meta["doc"]) or old.get("data_from") != meta["data_from"]:
            raise OffroadIrlError(f"{out} holds a study run with another config or data; "
                                  "choose another --out or delete it")
    t0 = time.perf_counter()
    if data_from is not None:
        datasets, exp = _data_of(doc, Path(data_from))
    atomic_write(stamp, json.dumps(meta, indent=2) + "\n")
    clock = [time.perf_counter()]

    def lap(stage: str) -> None:  # this call's wall time of a stage, added to timing.json
        now = time.perf_counter()
        record_stage(out, stage, now - clock[0])
        clock[0] = now

    if data_from is None:
        datasets = stage_drives(doc, out)
        lap("drives")
        exp = stage_split(doc, datasets, out)
        lap("split")
    runs = stage_train(doc, exp, out)
    lap("train")
    results = stage_eval(doc, exp, runs, out)
    table = {**results_table(doc, results), "provenance": study_provenance(config, data_from)}
    atomic_write(out / "results.json", json.dumps(table, indent=2) + "\n")
    lap("eval")
    timing = stage_timing(out, quick=quick)
    lap("kernel timing")
    _log("report")
    first = doc["study"].seeds[0]  # the figures draw the runs of the first seed
    shown = {f"{n}-{m}": runs[run_key(n, m, first)] for n in EXPERIMENTS
             for m in doc["study"].models if run_key(n, m, first) in runs}
    md = write_report(out, doc, exp, shown, results, timing)
    stage_models(doc, runs, out)
    lap("report")
    stages = json.loads((out / "timing.json").read_text())["stages_wall_s"]
    _log("stages (wall time over every call, timing.json): "
         + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items()))
    _log(f"study done in {time.perf_counter() - t0:.0f} s (this call): {md}")
    return md


__all__ = ["EXPERIMENTS", "EvalConfig", "StudyConfig", "load_study", "run_study"]
