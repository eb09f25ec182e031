"""Distributed training: two CPU ranks under torchrun (gloo) take the single-process run's
steps, write one run, resume after a rank is killed, and pass errors to each other.

The runs train 7 scenes with a global batch of 3, so that each epoch's batches (3, 3, 1)
split over the two ranks unevenly (2 + 1) and into an empty part (1 + 0).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import torch
from click.testing import CliRunner
from irl_scenes import write_block_dataset

from cli.irl import main as irl_cli
from conftest import REPO
from offroad_data.dataset.scenes import CHANNELS
from offroad_irl.checkpoints import load_checkpoint
from offroad_irl.distributed import ENV, Ranks
from offroad_irl.train import train
from offroad_irl.trainconfig import TrainConfig

CFG = dict(batch_size=3, n_iter=48, n_steps=48, hidden=8, samples=3, lr=3e-3, eval_every=2,
           checkpoint_every=2)
STEPS = 8
# The tolerances of the distributed run against one process, from a rounding budget. Both take
# the same float32 steps with sums in other orders (each rank its part of the batch, then the
# all-reduce; the single process one thread or two). One step's gradient of a weight passes
# through these float32 sums: the forward convolutions' (fan-in 9*25 + 8*25 + 8*9 + 8*9 + 4*9
# = 605 terms), soft value iteration and visitation (n_iter + n_steps = 96 recurrences), the
# backward convolutions' (fan-out 8*25 + 8*9 + 4*9 + 9 = 317) and the sum over the batch's
# cells (B*H*W = 3*16*16 = 768): n = 1786 roundings, at most eps32 of the magnitudes summed
# each (the worst case, linear in n; rounding that does not all go one way grows as sqrt(n)).
# Every step adds its own and passes the earlier ones on through the weights, so after STEPS
# steps the relative budget is C = STEPS * n * eps32 = 1.7e-3, relative to the magnitude of
# the terms, i.e. to a tensor's largest element, not to each element: a near-zero element
# (Adam's first moment, the failure seen on another CPU) carries the rounding of the larger
# terms that cancelled in it. Measured on AVX-512 and AVX2 CPUs, 1 and 2 threads, at most:
#   exp_avg m (linear in the gradients): atol C * max|m|; measured 4.0e-5 max|m| (42x)
#   exp_avg_sq v (quadratic): atol 2C * max|v|; measured 8.4e-5 max|v| (40x)
#   weights: an Adam step lr m/sqrt(v) carries m's relative error and half v's, 2C, and moves
#     a weight by at most about lr: ATOL = STEPS * lr * 2C = 8.2e-5; measured 7.9e-6 (10x),
#     from a net.0 weight whose gradient (6e-9) is as small as Adam's eps (1e-8), where the
#     step is most sensitive to its gradient's rounding
#   metrics (float64 sums of the float32 forward pass at these weights): rel C; measured 1.9e-6
_H = CFG["hidden"]  # the feature channels, convolutions of 5, 5, 3, 3, 3 cells, 16 x 16 scenes
_C = len(CHANNELS)
ROUNDINGS = (_C * 25 + _H * 25 + _H * 9 + _H * 9 + _H // 2 * 9 + CFG["n_iter"] + CFG["n_steps"]
             + _H * 25 + _H * 9 + _H // 2 * 9 + _C + CFG["batch_size"] * 16 * 16)
C = STEPS * ROUNDINGS * torch.finfo(torch.float32).eps
ATOL = STEPS * CFG["lr"] * 2 * C


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dist")
    (folder / "train.toml").write_text("[train]\n" + "".join(f"{k} = {v}\n"
                                                              for k, v in CFG.items()))
    return write_block_dataset(folder / "data", n_train=7, n_test=0, n_val=2, size=16, seed=2)


def _launch(script: list[str]) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
            "2", *script]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1",  # one thread per rank: 2 ranks, 2 cores
            "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO),
                                                        os.environ.get("PYTHONPATH")]))}


def _train_cmd(data, run, *options: str) -> list[str]:
    return _launch(["-m", "cli.irl", "train", "--distributed", str(data), "--out", str(run),
                    "--device", "cpu", "--quiet", "--dist-timeout", "60", *options])


def _torchrun(cmd: list[str]) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, env=_env(), cwd=REPO, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    return res


def _lines(run) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def _logged(run) -> int:
    """Complete lines in a run's metrics.jsonl (0 before it exists)."""
    path = run / "metrics.jsonl"
    return sum(x.endswith("}") for x in path.read_text().splitlines()) if path.exists() else 0


@pytest.fixture(scope="module")
def reference(data, tmp_path_factory):
    """An uninterrupted distributed run of STEPS steps."""
    run = tmp_path_factory.mktemp("ref") / "run"
    res = _torchrun(_train_cmd(data, run, "--config", str(data.parent / "train.toml"),
                               "--iterations", str(STEPS)))
    assert res.stdout.count(f"{run}: step {STEPS}:") == 1, res.stdout  # rank 0 reports
    return run


def test_two_ranks_take_the_single_process_steps(data, reference, tmp_path):
    train([data], tmp_path / "one", TrainConfig(**CFG, iterations=STEPS), device="cpu",
          progress=False)
    one, two = load_checkpoint(tmp_path / "one"), load_checkpoint(reference)
    assert one["step"] == two["step"] == STEPS
    first = tmp_path / "first"  # the weights before any step
    train([data], first, TrainConfig(**{**CFG, "lr": 1e-12}, iterations=1), device="cpu",
          progress=False)
    init = load_checkpoint(first)["model"]
    for key, value in one["model"].items():
        torch.testing.assert_close(two["model"][key], value, rtol=0, atol=ATOL, msg=key)
        if key.endswith("weight"):
            assert (value - init[key]).abs().max() > 100 * ATOL, key  # training moved them
    # Adam's first moment is proportional to the gradient (the update is not): the ranks'
    # gradients are averaged to the whole batch's, not summed or weighted by rank
    for k, state in one["optimizer"]["state"].items():
        theirs = two["optimizer"]["state"][k]
        for name, budget in (("exp_avg", C), ("exp_avg_sq", 2 * C)):
            torch.testing.assert_close(theirs[name], state[name], rtol=0,
                                       atol=budget * float(state[name].abs().max()))
    # one metrics line per step, from rank 0 alone, with the figures of the whole batch;
    # policy_reward comes from other samples (each rank draws its own)
    single, dist = _lines(tmp_path / "one"), _lines(reference)
    assert [r["step"] for r in dist] == list(range(1, STEPS + 1))
    for a, b in zip(single, dist, strict=True):
        assert a.keys() == b.keys()
        for key in ("loss", "expert_reward", "mu_mass_expert", "mu_mass_policy", "lr"):
            assert b[key] == pytest.approx(a[key], rel=C), (a["step"], key)
    assert [r["step"] for r in dist if "val_hd_cells" in r] == [2, 4, 6, 8]
    meta = json.loads((reference / "config.json").read_text())
    assert meta["distributed"] == {"ranks": 2, "backend": "gloo"}
    assert meta["train"] == TrainConfig(**CFG, iterations=STEPS).to_dict()
    assert (reference / "best.pt").exists()
    assert sorted(p.name for p in reference.parent.iterdir()) == ["run"]  # no lock, no temp


def test_a_killed_run_resumes_to_the_uninterrupted_weights(data, reference, tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen(_train_cmd(data, run, "--config", str(data.parent / "train.toml"),
                                       "--iterations", "1000"),
                            env=_env(), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        lock = tmp_path / ".run.lock"  # holds rank 0's pid
        for _ in range(6000):  # step 3 logged: the checkpoint of step 2 is written
            if _logged(run) >= 3 and lock.exists():
                break
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.02)
        else:
            pytest.fail("the run did not log 3 steps in 120 s")
        os.kill(int(lock.read_text().split()[0]), signal.SIGKILL)  # rank 0 dies mid-run
        output = proc.communicate(timeout=90)[0]  # and the other rank does not hang
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0, output
    killed_at = load_checkpoint(run)["step"]
    assert 2 <= killed_at < STEPS, killed_at
    _torchrun(_train_cmd(data, run, "--resume", "--iterations", str(STEPS)))
    a, b = load_checkpoint(reference), load_checkpoint(run)
    assert b["step"] == STEPS
    for key, value in a["model"].items():
        assert torch.equal(b["model"][key], value), key  # the same ranks' sums: bit for bit
    assert _lines(run) == _lines(reference)  # lines past the checkpoint were dropped


def test_an_error_on_one_rank_reaches_every_rank(tmp_path):
    """A rank that fails tells the others, which raise too instead of waiting for it."""
    script = tmp_path / "ranks.py"
    script.write_text(textwrap.dedent("""
        import sys
        from pathlib import Path

        from offroad_irl.distributed import process_group
        from offroad_irl.errors import OffroadIrlError, PlanningError

        def plan_my_scenes(rank):
            if rank == 1:
                raise PlanningError("scene 'x': cannot reach the goal")
            return "planned"

        def write_checkpoint():
            raise OSError("disk full")

        with process_group("cpu", timeout_s=60) as ranks:
            said = []
            for name, run in (("together", lambda: ranks.together(plan_my_scenes, ranks.rank)),
                              ("on_main", lambda: ranks.on_main(write_checkpoint))):
                try:
                    run()
                    said.append(f"{name}: no error")
                except (OffroadIrlError, OSError) as err:
                    said.append(f"{name}: {type(err).__name__}: {err}")
            said.append(f"sum: {ranks.sum({'scenes': ranks.rank + 1})}")
            Path(sys.argv[1], f"rank{ranks.rank}.txt").write_text("\\n".join(said))
    """))
    res = subprocess.run(_launch([str(script), str(tmp_path)]), env=_env(), cwd=REPO,
                         capture_output=True, text=True, timeout=50)  # < the group's timeout
    assert res.returncode == 0, res.stdout + res.stderr
    said = [(tmp_path / f"rank{r}.txt").read_text().splitlines() for r in range(2)]
    assert said[0] == ["together: PlanningError: rank 1: scene 'x': cannot reach the goal",
                       "on_main: OSError: disk full", "sum: {'scenes': 3.0}"]
    assert said[1] == ["together: PlanningError: scene 'x': cannot reach the goal",
                       "on_main: OffroadIrlError: rank 0 failed: OSError: disk full",
                       "sum: {'scenes': 3.0}"]


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_a_batch_splits_into_contiguous_parts_in_order(n):
    parts = [Ranks(rank, 2).part(list(range(10, 10 + n))) for rank in range(2)]
    assert parts[0] + parts[1] == list(range(10, 10 + n))
    assert len(parts[0]) - len(parts[1]) in (0, 1)


def test_distributed_needs_torchrun(data, tmp_path, monkeypatch):
    for name in ENV:
        monkeypatch.delenv(name, raising=False)
    res = CliRunner().invoke(irl_cli, ["train", str(data), "--out", str(tmp_path / "run"),
                                       "--distributed", "--device", "cpu", "--quiet"])
    assert res.exit_code == 1
    assert "RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT not set" in res.output
    assert "torchrun" in res.output
    assert not (tmp_path / "run").exists()
