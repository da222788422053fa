"""The method table, the grid on Ray Tune (planning, ASHA's rungs, two real smoke trials, a killed grid resumed)
and the aggregation (on synthetic metrics.jsonl files with hand-computed means and stds)."""
from __future__ import annotations

import importlib.util
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

ROOT = Path(__file__).resolve().parents[1]
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                               reason="the grid extra (Ray Tune) is not installed: pip install -e '.[grid]'")

import aggregate
import compare_logs
import grid
import plot_curves
import run_logs
import window_means
from edail_common.config import Config
from edail_common.methods import METHODS, build_discriminator, method_spec
from edail_trl.discriminators import DiffAILDiscriminator, DiffusionDiscriminator, MLPLogitDiscriminator
from edail_trl.errors import InputError
from edail_trl.exploration import ExploratorySplit
from edail_trl.objectives import DiscriminatorLoss
from edail_trl.transforms import AsymmetricReward

torch.set_num_threads(1)


# ---- method table -----------------------------------------------------------------------------------------------

def Cfg(method: str = "edail", **overrides) -> Config:  # noqa: N802  (reads like the class it stands for)
    """A small real :class:`Config` (negatives ``below_tau``, so that the methods which force ``all`` show)."""
    return Config.from_flat(method=method, **{"negatives": "below_tau", "disc_hidden": 32, "disc_depth": 2,
                                              **overrides})


def test_method_table_forces_the_ablation_values():
    expect = {  # method: (exploratory, bias, negatives, discriminator class)
        "edail": (True, 0.4, "below_tau", DiffusionDiscriminator),
        "drail": (False, 0.0, "all", DiffusionDiscriminator),
        "drail-positive": (False, 20.0, "all", DiffusionDiscriminator),  # DRAIL code's airl-positive
        "diffail": (False, 0.0, "all", DiffAILDiscriminator),
        "gail": (False, 0.0, "all", MLPLogitDiscriminator),
        "edail-explore-only": (True, 0.0, "below_tau", DiffusionDiscriminator),
        "edail-asym-only": (False, 0.4, "all", DiffusionDiscriminator),
        "smiling": (False, 0.0, "all", TensorDictModule),  # around edail_trl.score_matching.ScoreMatchingScorer
    }
    assert set(METHODS) == {*expect, "bc"}
    for name, (explo, bias, neg, cls) in expect.items():
        cfg = Cfg(name)  # a config holds its method's fixed values from the start
        assert (cfg.exploratory, cfg.edail.bias, cfg.edail.negatives) == (explo, bias, neg), name
        assert Config.from_saved(cfg.flat()) == cfg  # a saved run comes back the same (resume)
        assert type(build_discriminator(METHODS[name], cfg, 4, 2)) is cls
        assert METHODS[name].trainer == "adversarial" and METHODS[name].paper
    assert METHODS["bc"].trainer == "bc" and build_discriminator(METHODS["bc"], Cfg("bc"), 4, 2) is None
    assert Cfg(bias=3.0).edail.bias == 3.0  # edail keeps --bias (sweeps)
    diffail = build_discriminator(METHODS["diffail"], Cfg(), 4, 2)
    assert diffail.alpha_bar.numel() == 10  # T = 10
    with pytest.raises(ValueError, match="unknown method 'sac'"):
        method_spec("sac")


@pytest.mark.parametrize("name", [m for m in METHODS if METHODS[m].trainer == "adversarial"
                                  and METHODS[m].discriminator != "smiling"])  # no classifier: test_score_matching
def test_each_adversarial_method_composes_one_update_and_reward(name):
    """One discriminator step and one reward computation from the library pieces the spec names."""
    torch.manual_seed(0)
    spec, cfg = METHODS[name], Cfg(name)
    disc = build_discriminator(spec, cfg, 4, 2)
    loss_fn = DiscriminatorLoss(disc, negatives=cfg.edail.negatives)
    split = ExploratorySplit(tau_min=0.0, capacity=64)  # tau 0: every pair is exploratory
    reward = AsymmetricReward(cfg.edail.bias, reward_map=spec.reward_map)
    pairs = lambda n: TensorDict(observation=torch.randn(n, 4), action=torch.randn(n, 2), batch_size=[n])  # noqa: E731
    batch = pairs(16)
    batch["next"] = TensorDict(reward=torch.zeros(16, 1), done=torch.zeros(16, 1, dtype=torch.bool), batch_size=[16])
    loss_in = TensorDict(expert=pairs(8), agent=pairs(8), tau=torch.tensor(split.tau))
    if spec.exploratory:
        with torch.no_grad():
            split(disc(batch.clone()))
        loss_in["exploratory"] = split.sample(8)
    out = loss_fn(loss_in)
    out["loss_discriminator"].backward()
    assert all(p.grad is not None for p in disc.parameters() if p.requires_grad)
    assert int(out["num_exploratory"]) == (8 if spec.exploratory else 0)
    with torch.no_grad():
        r = reward(disc(batch))["next", "reward"]
    logit = batch["disc_logit"]
    expected = torch.nn.functional.softplus(logit) if spec.reward_map == "gail" else logit + cfg.edail.bias
    assert torch.allclose(r, expected, atol=1e-6)


# ---- grid on Ray Tune -------------------------------------------------------------------------------------------

def test_plan_names_flags_and_run_dirs(tmp_path):
    runs = grid.plan(["maze2d", "fetchpush"], ["edail", "gail"], [0.01], [0, 1], total_frames=1000,
                     output_dir=tmp_path / "grid", extra=["--preset", "smoke"])
    assert [r.name for r in runs[:4]] == ["edail_maze2d_0.01_s0", "edail_maze2d_0.01_s1",
                                          "gail_maze2d_0.01_s0", "gail_maze2d_0.01_s1"]
    assert len(runs) == 8 and len({r.name for r in runs}) == 8
    first = runs[0]
    assert first.task == "maze2d" and first.run_dir == str(tmp_path / "grid" / "edail_maze2d_0.01_s0")
    flags = dict(zip(first.argv[::2], first.argv[1::2]))
    assert flags == {"--method": "edail", "--seed": "0", "--demo-fraction": "0.01", "--total-frames": "1000",
                     "--output-dir": str(tmp_path / "grid"), "--run-name": "edail_maze2d_0.01_s0",
                     "--logger": "csv", "--progress": "false", "--threads": "1", "--preset": "smoke"}
    swept = grid.plan(["maze2d"], ["edail"], [0.1], [0], total_frames=10, output_dir=tmp_path, biases=[0.4, 3],
                      threads=2, extra=["--threads=4"])
    assert [r.name for r in swept] == ["edail_maze2d_0.1_b0.4_s0", "edail_maze2d_0.1_b3_s0"]
    assert swept[1].argv[-3:] == ["--bias", "3", "--threads=4"] and "--threads" not in swept[1].argv  # extra wins
    relative = grid.plan(["maze2d"], ["edail"], [0.01], [0], total_frames=10, output_dir=Path("runs"))
    assert Path(relative[0].run_dir).is_absolute()  # a trial runs in another working directory


def test_dry_run_shows_each_runs_state_and_runs_nothing(tmp_path, capsys):
    out = tmp_path / "grid"
    (out / "edail_maze2d_0.01_s1").mkdir(parents=True)
    (out / "edail_maze2d_0.01_s1" / "final.pt").write_text("x")
    (out / "bc_maze2d_0.01_s0").mkdir(parents=True)
    (out / "bc_maze2d_0.01_s0" / "checkpoint.pt").write_text("x")
    rc = grid.main(["--tasks", "maze2d", "--methods", "edail", "bc", "--seeds", "0", "1", "--total-frames", "1e3",
                    "--output-dir", str(out), "--dry-run", "--", "--eval-interval", "5"])
    text = capsys.readouterr().out
    assert rc == 0 and sorted(p.name for p in out.iterdir()) == ["bc_maze2d_0.01_s0", "edail_maze2d_0.01_s1"]
    assert "4 trials: 1 done, 1 resume, 2 new" in text
    assert "done    edail_maze2d_0.01_s1: edail_maze2d.py --method edail" in text
    assert "resume  bc_maze2d_0.01_s0" in text and "--total-frames 1000" in text and "--eval-interval 5" in text


def test_bad_grids_are_errors(capsys, monkeypatch, tmp_path):
    with pytest.raises(SystemExit):
        grid.main(["--tasks", "nope", "--total-frames", "10"])
    assert "no recipe for ['nope']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        grid.main(["--tasks", "maze2d", "fetchpush", "--total-frames", "10", "--early-stop", "asha"])
    assert "--early-stop asha ranks every trial of the grid against the others: give one task" in \
        capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # an install without the grid extra
    with pytest.raises(SystemExit):
        grid.main(["--tasks", "maze2d", "--total-frames", "10", "--output-dir", str(tmp_path)])
    assert "the grid runs on Ray Tune: pip install -e '.[grid]'" in capsys.readouterr().err


@needs_ray
def test_asha_stops_a_trial_below_the_rung_cutoff_in_frames():
    """ASHA as the grid configures it: rungs in frames, higher score better, 1/3 kept at each rung."""
    from ray.tune.schedulers import TrialScheduler

    assert grid.make_scheduler("none", 1000, 100, 3) is None
    asha = grid.make_scheduler("asha", total_frames=900, grace_frames=100, reduction_factor=3)
    trials = [type("T", (), {"trial_id": str(i)})() for i in range(3)]
    for t in trials:
        asha.on_trial_add(None, t)
    act = lambda t, frames, score: asha.on_trial_result(None, t, {"frames": frames, "score": score})  # noqa: E731
    assert act(trials[0], 50, 0.0) == TrialScheduler.CONTINUE   # before the first rung (100 frames)
    assert act(trials[0], 100, 0.9) == TrialScheduler.CONTINUE  # first at the rung: nothing to compare with
    assert act(trials[1], 100, 0.5) == TrialScheduler.STOP      # below the top third of [0.9]
    assert act(trials[2], 100, 0.95) == TrialScheduler.CONTINUE
    assert asha.on_trial_result(None, trials[2], {"frames": 120}) == TrialScheduler.CONTINUE  # no score: ignored


def _grid(out: Path, *args: str, seeds=("0", "1"), frames="1024") -> list[str]:
    return [sys.executable, str(ROOT / "recipes" / "grid.py"), "--tasks", "maze2d", "--methods", "edail",
            "--seeds", *seeds, "--total-frames", frames, "--output-dir", str(out), "--num-cpus", "2", *args,
            "--", "--preset", "smoke"]


GRID_ENV = {"TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "0", "RAY_DEDUP_LOGS": "0"}


def _frames(run: Path) -> list[int]:
    return [json.loads(line)["frames"] for line in (run / "metrics.jsonl").read_text().splitlines()]


@needs_ray
@pytest.mark.timeout(600)
def test_grid_trains_two_smoke_trials_on_ray_tune_and_never_reruns_them(tmp_path):
    import os

    out = tmp_path / "grid"
    env = {**os.environ, **GRID_ENV}
    done = subprocess.run(_grid(out), capture_output=True, text=True, env=env, timeout=500)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "2 trials: 2 done, 0 stopped, 0 errored" in done.stdout
    runs = [out / f"edail_maze2d_0.01_s{s}" for s in (0, 1)]
    for run in runs:
        assert (run / "final.pt").exists() and (run / "policy.pt").exists()
        assert _frames(run) == [512, 1024]  # two iterations, each with an evaluation (the last one is the final)
    # what each trial reported to Tune: frames, the evaluation, and score = the task's metric
    (record,) = [p for p in out.iterdir() if p.name.startswith("tune_")]
    results = [json.loads(line) for line in (record / "edail_maze2d_0.01_s0" / "result.json").read_text().splitlines()]
    assert [r["frames"] for r in results] == [512, 1024]
    assert all(r["score"] == r["eval/success_rate"] for r in results) and results[-1]["checkpoint_dir_name"]
    logged = {json.dumps(r, sort_keys=True) for r in (json.loads(x) for x in (runs[0] / "metrics.jsonl")
                                                       .read_text().splitlines()) if "eval/return" in r}
    assert len(logged) == 2
    # the grid's results aggregate as any runs do (Tune's folder holds no run)
    rows = aggregate.run([out], tmp_path / "results.md", budgets=[1024], plots=False)
    assert [(r["method"], r["seeds"], r["finished"]) for r in rows] == [("edail", 2, 2)]
    # the same command again: Tune restores the finished grid and trains nothing
    before = {run: (run / "metrics.jsonl").read_bytes() for run in runs}
    again = subprocess.run(_grid(out), capture_output=True, text=True, env=env, timeout=500)
    assert again.returncode == 0 and "[grid] restoring" in again.stdout, again.stdout[-3000:]
    assert "2 trials: 2 done" in again.stdout
    assert all((run / "metrics.jsonl").read_bytes() == before[run] for run in runs)
    # a kill while Tune wrote its searcher state leaves it cut short: the record goes aside, the grid starts
    # afresh, and each trial finds its run already done
    searcher = sorted(record.glob("basic-variant-state-*.json"))[-1]  # the newest is the one read
    searcher.write_bytes(searcher.read_bytes()[:100])
    cut = subprocess.run(_grid(out), capture_output=True, text=True, env=env, timeout=500)
    assert cut.returncode == 0 and "2 trials: 2 done" in cut.stdout, cut.stdout[-3000:] + cut.stderr[-3000:]
    assert "its Tune record is unreadable" in cut.stdout and "Failed to restore" not in cut.stdout + cut.stderr
    assert all((run / "metrics.jsonl").read_bytes() == before[run] for run in runs)
    # a bigger grid over the same runs: its own Tune record; the finished runs report, only seed 2 trains
    more = subprocess.run(_grid(out, seeds=("0", "1", "2")), capture_output=True, text=True, env=env, timeout=500)
    assert more.returncode == 0 and "3 trials: 3 done" in more.stdout, more.stdout[-3000:]
    assert "[grid] edail_maze2d_0.01_s0: done" in more.stdout and "[grid] edail_maze2d_0.01_s2: new" in more.stdout
    assert all((run / "metrics.jsonl").read_bytes() == before[run] for run in runs)
    records = [p.name for p in out.iterdir() if p.name.startswith("tune_")]
    assert len(records) == 3 and f"{record.name}.unreadable" in records  # two grids, and the record set aside
    # naming another grid's record is refused (before Ray starts) rather than mixed in
    with pytest.raises(SystemExit, match="holds another grid; give another --name"):
        grid.main(_grid(out, "--name", record.name, seeds=("5",))[2:])


@needs_ray
def test_an_unreadable_tune_record_is_moved_aside_and_the_grid_starts_afresh(tmp_path, capsys):
    """A kill while Tune rewrites its experiment state leaves the file empty; restoring it would fail on the
    missing trials, so the record goes aside (nothing is lost: the trials resume from their run dirs)."""
    from dataclasses import asdict

    trials = grid.plan(["maze2d"], ["edail"], [0.01], [0, 1], total_frames=10, output_dir=tmp_path)
    record = grid.experiment_dir(tmp_path, trials)

    def write_record(state: str) -> None:
        record.mkdir()
        (record / "tuner.pkl").write_bytes(b"Tune's own pickle")  # what Tuner.can_restore looks for
        (record / "grid_plan.json").write_text(json.dumps([asdict(t) for t in trials]))
        (record / "experiment_state-2026-01-01_00-00-00.json").write_text('{"trial_data": []}')
        (record / "experiment_state-2026-01-01_00-00-09.json").write_text(state)  # the newest is the one read

    write_record('{"trial_data": []}')
    assert grid.tune_record_readable(record) and grid.restorable(record, trials)
    (record / "experiment_state-2026-01-01_00-00-09.json").write_text("")  # killed mid-write
    assert not grid.tune_record_readable(record)
    assert not grid.restorable(record, trials) and not record.exists()
    assert (tmp_path / f"{record.name}.unreadable" / "tuner.pkl").exists()
    assert f"{record.name}.unreadable; starting afresh, each trial from its own checkpoint" in capsys.readouterr().out
    write_record("{")  # a second one goes beside the first, never over it
    assert not grid.restorable(record, trials) and (tmp_path / f"{record.name}.unreadable1").is_dir()
    record.mkdir()
    (record / "tuner.pkl").write_bytes(b"")
    assert not grid.tune_record_readable(record)  # no experiment state written yet
    # a record made with another --max-concurrent goes aside too: Tune would restore the old value
    shutil.rmtree(record)
    write_record('{"trial_data": []}')
    (record / "grid_options.json").write_text(json.dumps({"max_concurrent": 1}))
    assert grid.restorable(record, trials, max_concurrent=1)
    assert not grid.restorable(record, trials, max_concurrent=2) and not record.exists()
    assert (tmp_path / f"{record.name}.max_concurrent_1" / "grid_plan.json").exists()
    assert "its Tune record runs another --max-concurrent than 2" in capsys.readouterr().out


@needs_ray
def test_a_grid_that_tune_ran_only_in_part_exits_1_naming_the_missing_trials(tmp_path, monkeypatch, capsys):
    """Should Tune start afresh from a record it cannot read and run fewer trials than planned, the grid
    says which and exits 1 rather than printing a table of what ran as a success."""
    import ray

    monkeypatch.setattr(ray, "init", lambda **kwargs: None)
    monkeypatch.setattr(ray, "shutdown", lambda: None)

    def result(seed: int):  # what Tune's ResultGrid yields, as far as the grid reads it
        trial = {"name": f"edail_maze2d_0.01_s{seed}", "run_dir": str(tmp_path)}
        return type("Result", (), {"config": {"trial": trial}, "metrics": {"frames": 10, "score": 0.5},
                                   "error": None})()

    argv = ["--tasks", "maze2d", "--seeds", "0", "1", "--total-frames", "10", "--output-dir", str(tmp_path)]
    monkeypatch.setattr(grid, "fit", lambda trials, **kwargs: [result(0)])
    assert grid.main(argv) == 1
    out = capsys.readouterr().out
    assert "1 trials: 0 done, 1 stopped, 0 errored" in out
    assert "[grid] not started: edail_maze2d_0.01_s1; the same command again runs them" in out
    monkeypatch.setattr(grid, "fit", lambda trials, **kwargs: [result(0), result(1)])
    assert grid.main(argv) == 0


@needs_ray
def test_a_tune_record_with_its_searcher_state_cut_short_is_unreadable(tmp_path):
    """Tune pickles its searcher's state beside the experiment state; a kill while it was written leaves a
    cut pickle, on which Tune's own restore fails (and, for a record that was restored before, starts an
    empty grid), so the record counts as unreadable and goes aside."""
    import ray.cloudpickle as cloudpickle

    (tmp_path / "experiment_state-2026-01-01_00-00-00.json").write_text('{"trial_data": []}')
    searcher = cloudpickle.dumps({"_finished": True, "_iterators": []})
    (tmp_path / "basic-variant-state-2026-01-01_00-00-00.json").write_bytes(searcher[:7])  # an older one, cut
    (tmp_path / "basic-variant-state-2026-01-01_00-00-09.json").write_bytes(searcher)
    assert grid.tune_record_readable(tmp_path)  # only the newest is read, by Tune as here
    (tmp_path / "basic-variant-state-2026-01-01_00-00-09.json").write_bytes(searcher[:len(searcher) // 2])
    assert not grid.tune_record_readable(tmp_path)
    (tmp_path / "basic-variant-state-2026-01-01_00-00-09.json").write_bytes(b"")
    assert not grid.tune_record_readable(tmp_path)


@needs_ray
@pytest.mark.timeout(600)
def test_a_killed_grid_resumes_each_trial_from_its_own_checkpoint(tmp_path):
    """SIGKILL to the whole grid (driver, Ray, workers: a crashed node) once both runs have a checkpoint; the
    same command then restores the grid and each trial resumes from its run's checkpoint.pt."""
    import os

    out = tmp_path / "grid"
    env = {**os.environ, **GRID_ENV}
    cmd = _grid(out, frames="8192")
    log = (tmp_path / "first.log").open("w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    runs = [out / f"edail_maze2d_0.01_s{s}" for s in (0, 1)]
    deadline = time.monotonic() + 400
    try:
        while not all((run / "checkpoint.pt").exists() for run in runs):
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "first.log").read_text()[-3000:]
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        log.close()
    assert not any((run / "final.pt").exists() for run in runs)  # killed part-way
    killed_at = {run: _frames(run)[-1] for run in runs}
    assert all(0 < f < 8192 for f in killed_at.values())
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=500)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "2 trials: 2 done, 0 stopped, 0 errored" in again.stdout
    for run in runs:
        assert f"[grid] {run.name}: resume" in again.stdout
        frames = _frames(run)
        # one log: rows logged after the checkpoint it resumed from were dropped, then it went on to the end
        assert frames == list(range(512, 8193, 512))
        assert (run / "final.pt").exists()


# ---- aggregation ------------------------------------------------------------------------------------------------

def write_run(root: Path, task: str, method: str, seed: int, evals: list[tuple[int, float]], *,
              fraction: float = 0.01, finished: bool = True, metric: str = "eval/success_rate",
              extra_frames: int | None = None) -> Path:
    run = root / grid.run_name(method, task, fraction, seed)
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(dict(task=task, method=method, seed=seed, demo_fraction=fraction)))
    rows = []
    for frames, value in evals:
        rows.append({"frames": frames, "train/episode_return": 1.0})  # a training row without the metric
        rows.append({"frames": frames, metric: value, "eval/episode_length": 10.0})
    if extra_frames is not None:
        rows.append({"frames": extra_frames, "train/episode_return": 1.0})
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if finished:
        (run / "final.pt").write_text("x")
    return run


@pytest.fixture
def synthetic_runs(tmp_path):
    root = tmp_path / "runs"
    # edail, 3 seeds: evals at 100/200/300 frames
    write_run(root, "maze2d", "edail", 0, [(100, 0.2), (200, 0.4), (300, 0.5)])
    write_run(root, "maze2d", "edail", 1, [(100, 0.4), (200, 0.6), (300, 0.7)])
    write_run(root, "maze2d", "edail", 2, [(100, 0.0), (200, 0.8), (300, 0.9)])
    # gail, 2 seeds, seed 1 unfinished: reached 250 frames, last eval at 200
    write_run(root, "maze2d", "gail", 0, [(100, 0.1), (200, 0.3), (300, 0.3)])
    write_run(root, "maze2d", "gail", 1, [(100, 0.3), (200, 0.5)], finished=False, extra_frames=250)
    # bc: no env frames, 2 seeds
    write_run(root, "maze2d", "bc", 0, [(0, 0.6)])
    write_run(root, "maze2d", "bc", 1, [(0, 0.8)])
    # a return task
    write_run(root, "hopper", "edail", 0, [(100, 1000.0), (200, 2000.0)], metric="eval/return")
    write_run(root, "hopper", "edail", 1, [(100, 1500.0), (200, 3000.0)], metric="eval/return")
    # a run that has not evaluated yet is ignored
    (root / "empty_run").mkdir()
    (root / "empty_run" / "config.json").write_text(json.dumps(dict(task="maze2d", method="edail", seed=9,
                                                                    demo_fraction=0.01)))
    (root / "empty_run" / "metrics.jsonl").write_text(json.dumps({"frames": 10, "train/x": 1.0}) + "\n")
    return root


def approx(stat, mean, std, n):
    assert stat is not None
    assert stat[0] == pytest.approx(mean) and stat[1] == pytest.approx(std) and stat[2] == n


def test_aggregation_means_stds_and_budgets(synthetic_runs, tmp_path):
    out = tmp_path / "docs" / "results_grid.md"
    rows = aggregate.run([synthetic_runs], out, budgets=[150, 250, 300, 1000])
    by = {(r["task"], r["method"]): r for r in rows}
    assert set(by) == {("maze2d", "edail"), ("maze2d", "gail"), ("maze2d", "bc"), ("hopper", "edail")}
    e = by["maze2d", "edail"]
    assert e["seeds"] == 3 and e["finished"] == 3
    approx(e["final"], 0.7, math.sqrt((0.2 ** 2 + 0 + 0.2 ** 2) / 3), 3)         # 0.5, 0.7, 0.9
    approx(e[150], 0.2, math.sqrt((0 + 0.2 ** 2 + 0.2 ** 2) / 3), 3)             # 0.2, 0.4, 0.0
    approx(e[250], 0.6, math.sqrt((0.2 ** 2 + 0 + 0.2 ** 2) / 3), 3)             # 0.4, 0.6, 0.8
    approx(e[300], 0.7, math.sqrt(0.08 / 3), 3)
    assert e[1000] is None  # no run reached 1000 frames
    g = by["maze2d", "gail"]
    assert g["seeds"] == 2 and g["finished"] == 1
    approx(g["final"], 0.4, 0.1, 2)         # 0.3 and the unfinished run's last eval 0.5
    approx(g[250], 0.4, 0.1, 2)             # seed 1 reached 250 frames: its eval at 200 counts
    approx(g[300], 0.3, 0.0, 1)             # seed 1 never got to 300
    b = by["maze2d", "bc"]
    for key in ("final", 150, 1000):        # offline: counts at every budget
        approx(b[key], 0.7, 0.1, 2)
    h = by["hopper", "edail"]
    assert h["metric"] == "eval/return"
    approx(h["final"], 2500.0, 500.0, 2)

    text = out.read_text()
    assert "| maze2d | edail | 1% | 3 | 70.0 ± 16.3 | 20.0 ± 16.3 | 60.0 ± 16.3 | 70.0 ± 16.3 | — |" in text
    assert "| maze2d | gail | 1% | 2 (1 finished) | 40.0 ± 10.0 | " in text and "30.0 ± 0.0 (n=1)" in text
    assert "| hopper | edail | 1% | 2 | 2500.0 ± 500.0 |" in text
    assert "@150 | @250 | @300 | @1k" in text
    assert "### Return" in text and "### Success rate (%)" in text
    for task in ("maze2d", "hopper"):
        png = out.parent / "figures" / f"curves_{task}_0.01.png"
        assert png.stat().st_size > 1000 and f"(figures/curves_{task}_0.01.png)" in text


def test_aggregation_group_by_extra_field_and_cli(synthetic_runs, tmp_path, capsys):
    for run in synthetic_runs.glob("edail_maze2d_*"):
        cfg = json.loads((run / "config.json").read_text())
        cfg["bias"] = 0.4 if run.name.endswith(("s0", "s1")) else 3.0
        (run / "config.json").write_text(json.dumps(cfg))
    out = tmp_path / "r.md"
    aggregate.main([str(synthetic_runs), "--out", str(out), "--budgets", "--group-by", "task", "method", "bias",
                    "--no-plots"])
    assert "wrote" in capsys.readouterr().out
    text = out.read_text()
    assert "| maze2d | edail | 0.4 | 2 | 60.0 ± 10.0 |" in text and "| maze2d | edail | 3.0 | 1 | 90.0 ± 0.0 |" in text
    assert not (tmp_path / "figures").exists()


def test_aggregation_reads_committed_logs_and_draws_the_paper_number(tmp_path, capsys):
    """Committed runs (``metrics.jsonl.gz``, no ``final.pt``) aggregate like live ones: finished when their log
    reaches ``total_frames`` (BC: ``bc_steps``); ``--reference TASK=VALUE`` draws the paper's number."""
    import gzip

    root = tmp_path / "committed"
    for name, config, rows in [
            ("edail_maze2d_0.01_s0", dict(total_frames=300), [{"frames": 300, "eval/success_rate": 0.8}]),
            ("edail_maze2d_0.01_s1", dict(total_frames=300), [{"frames": 200, "eval/success_rate": 0.6}]),
            ("bc_maze2d_0.01_s0", dict(total_frames=300, bc_steps=50),
             [{"frames": 0, "bc/step": 50.0, "eval/success_rate": 0.4}])]:
        run = root / name
        run.mkdir(parents=True)
        method = name.split("_")[0]
        (run / "config.json").write_text(json.dumps(dict(task="maze2d", method=method, seed=int(name[-1]),
                                                         demo_fraction=0.01, **config)))
        (run / "metrics.jsonl.gz").write_bytes(gzip.compress("".join(json.dumps(r) + "\n" for r in rows).encode()))
    out = tmp_path / "r.md"
    aggregate.main([str(root), "--out", str(out), "--budgets", "--reference", "maze2d=0.8312"])
    text = out.read_text()
    assert "| maze2d | edail | 1% | 2 (1 finished) | 70.0 ± 10.0 |" in text
    assert "| maze2d | bc | 1% | 1 | 40.0 ± 0.0 |" in text
    assert (tmp_path / "figures" / "curves_maze2d_0.01.png").stat().st_size > 1000
    aggregate.main([str(root), "--out", str(out), "--budgets", "--no-plots", "--finished-only"])
    assert "| maze2d | edail | 1% | 1 | 80.0 ± 0.0 |" in out.read_text()  # seed 1 stopped at 200 of 300 frames
    with pytest.raises(InputError, match="no finished run with evaluations under"):
        aggregate.run([root / "edail_maze2d_0.01_s1"], out, budgets=[], plots=False, finished_only=True)
    with pytest.raises(SystemExit):
        aggregate.main([str(root), "--out", str(out), "--reference", "maze2d"])
    assert "expected TASK=VALUE (e.g. maze2d=0.8312), got 'maze2d'" in capsys.readouterr().err


# ---- window means -----------------------------------------------------------------------------------------------

def test_window_means_reads_plain_and_gzipped_logs_and_skips_nan(tmp_path, capsys):
    import gzip

    rows = [{"frames": 0, "train/success_rate": 0.0}, {"frames": 150, "train/success_rate": 0.1},
            {"frames": 199, "train/success_rate": float("nan")}, {"frames": 200, "eval/success_rate": 0.5},
            {"frames": 250, "train/success_rate": 0.3}, {"frames": 390, "train/success_rate": 0.5}]
    text = "".join(json.dumps(r) + "\n" for r in rows)
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "metrics.jsonl").write_text(text)
    (tmp_path / "b").mkdir()
    with gzip.open(tmp_path / "b" / "metrics.jsonl.gz", "wt") as f:
        f.write(text + json.dumps({"frames": 420, "train/success_rate": 1.0}) + "\n")
    # window 0: mean(0.0, 0.1) (NaN skipped); window 1: mean(0.3, 0.5); the eval row has no train metric
    assert run_logs.window_means(run_logs.read_rows(tmp_path / "a"), "train/success_rate", 200) == \
        pytest.approx({0: 0.05, 1: 0.4})
    table = window_means.main([str(tmp_path / "a"), str(tmp_path / "b" / "metrics.jsonl.gz"), "--window", "200"])
    assert table.splitlines()[0] == "| run | 0–0.0002M | 0.0002–0.0004M | 0.0004–0.0006M |"
    assert "| a | 5.0 | 40.0 | – |" in table and "| b | 5.0 | 40.0 | 100.0 |" in table
    assert table in capsys.readouterr().out
    frames, values = run_logs.read_curve(tmp_path / "b", "train/success_rate")  # the curves read .gz too
    assert frames.tolist() == [0, 150, 199, 250, 390, 420] and values[-1] == 1.0
    (tmp_path / "edail_maze2d_0.01_s2").mkdir()
    (tmp_path / "edail_maze2d_0.01_s2" / "metrics.jsonl").write_text(text)
    assert run_logs.group_name(tmp_path / "edail_maze2d_0.01_s2") == "edail_maze2d_0.01"
    assert run_logs.group_name(tmp_path / "edail_maze2d_0.01_s2" / "metrics.jsonl") == "edail_maze2d_0.01"
    assert run_logs.group_name(tmp_path / "edail_fetchpush_0.01_s3_bootsucc_5e6") == "edail_fetchpush_0.01_bootsucc_5e6"
    assert run_logs.group_name(tmp_path / "edail_fetchpush_0.01_smoke_s1") == "edail_fetchpush_0.01_smoke"


def test_curves_draw_mean_band_each_seed_and_the_reference(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = [(np.array([0.0, 10.0]), np.array([0.0, 1.0])), (np.array([0.0, 10.0]), np.array([0.0, 0.5]))]
    fig, ax = plt.subplots()
    run_logs.draw(ax, {"edail": seeds}, per_seed=True, reference=0.8467)
    mean, seed0, seed1, paper = ax.get_lines()
    assert mean.get_ydata()[-1] == pytest.approx(0.75) and mean.get_label() == "edail (2 seeds)"
    assert seed0.get_ydata().tolist() == [0.0, 1.0] and seed1.get_color() == mean.get_color()
    assert paper.get_label() == "paper (0.8467)" and list(paper.get_ydata()) == [0.8467, 0.8467]
    assert len(ax.collections) == 1  # one +-std band for the one group
    plt.close(fig)
    run = tmp_path / "edail_fetchpush_0.01_s0"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps({"frames": f, "eval/success_rate": v}) + "\n"
                                               for f, v in [(0, 0.0), (5, 0.5)]))
    plot_curves.main([str(run), "--per-seed", "--reference", "0.8467", "--out", str(tmp_path / "c.png")])
    assert (tmp_path / "c.png").stat().st_size > 1000


@pytest.mark.parametrize("module", ["rows", "reference"])
def test_run_logs_examples_run(module: str) -> None:
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(f"run_logs.{module}"))
    assert result.attempted > 0 and result.failed == 0


def test_window_means_errors_name_the_problem(tmp_path):
    with pytest.raises(InputError,
                       match=r"holds neither metrics.jsonl\(.gz\) nor a reference run's ref_log.jsonl\(.gz\)"):
        run_logs.read_rows(tmp_path)
    with pytest.raises(ValueError, match="window must be positive, got 0"):
        run_logs.window_means([], "m", 0)
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"frames": 1, "disc/d_expert": 0.5, "train/x": 1.0}) + "\n")
    with pytest.raises(ValueError, match="no run logged the metric 'disc/size'; their disc/ metrics: disc/d_expert$"):
        window_means.main([str(tmp_path), "--metric", "disc/size"])
    # a live run's half-written last row is skipped; anything else that is not JSON is an error naming the line
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"frames": 1, "m": 0.5}) + "\n" + '{"frames": 2, "m"')
    assert run_logs.read_rows(tmp_path) == [{"frames": 1, "m": 0.5}]
    (tmp_path / "train.log").write_text("UserWarning: something\n" + json.dumps({"frames": 1}) + "\n")
    with pytest.raises(ValueError, match=r"train.log:1 is not a JSON row of a metrics log \(Expecting value\)"):
        run_logs.read_rows(tmp_path / "train.log")


# ---- where two logs part ----------------------------------------------------------------------------------------

def test_compare_logs_finds_where_two_runs_part_on_their_shared_metrics(tmp_path, capsys):
    nan = float("nan")
    base = [{"frames": 8, "m": 0.5, "train/success_rate": nan, "time/fps": 300.0},
            {"frames": 16, "m": 0.7, "train/success_rate": 0.1, "time/fps": 310.0},
            {"frames": 24, "m": 0.9, "train/success_rate": 0.2, "time/fps": 320.0}]
    # a rerun: other timings, one more metric (newer code), and from the third row other values
    rerun = [{**r, "time/fps": 400.0, "disc/new": 1.0} for r in base]
    rerun[2] = {**rerun[2], "m": 0.8, "train/success_rate": 0.3}
    for name, rows in (("a", base), ("b", rerun)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    a, b = compare_logs.read_rows(tmp_path / "a"), compare_logs.read_rows(tmp_path / "b")
    assert compare_logs.shared_prefix(a, b) == 2  # NaN equals NaN, time/* and the extra metric left out
    assert compare_logs.shared_prefix(a, b, ignore=()) == 0  # with the timings compared, the first row differs
    line = compare_logs.main([str(tmp_path / "a"), str(tmp_path / "b")])
    assert line == ("2 identical rows of 3 and 3, to 16 frames; they part at row 2 (24 / 24 frames: m, "
                    "train/success_rate); not compared, in one log only: disc/new")
    assert line in capsys.readouterr().out
    assert compare_logs.report(a[:2], b) == ("2 identical rows of 2 and 3, to 16 frames; the shorter log ends there; "
                                             "not compared, in one log only: disc/new")
    assert compare_logs.report(a, a) == "3 identical rows of 3 and 3, to 24 frames; the logs are identical"
    with pytest.raises(ValueError, match=r"a log is empty \(0 and 3 rows\)"):
        compare_logs.report([], a)


def test_compare_logs_docstring_example_runs():
    import doctest

    result = doctest.testmod(compare_logs)
    assert result.attempted > 0 and result.failed == 0


def test_final_episodes_scores_from_saved_evaluations_or_a_long_own_evaluation(synthetic_runs, tmp_path):
    """``--final-episodes N``: a run's ``final_eval_<N>.json`` (``evaluate.py --save``) scores it; a finished run
    evaluated on N episodes (BC) scores by its last evaluation; any other run is left out of that column."""
    for seed, rate in ((0, 0.55), (1, 0.75)):  # edail seed 2 has no saved evaluation
        (synthetic_runs / f"edail_maze2d_0.01_s{seed}" / "final_eval_200.json").write_text(
            json.dumps({"success_rate": rate, "return": rate, "episodes": 200.0}))
    for seed in (0, 1):
        config = synthetic_runs / f"bc_maze2d_0.01_s{seed}" / "config.json"
        config.write_text(json.dumps({**json.loads(config.read_text()), "eval_episodes": 200 if seed else 20}))
    (synthetic_runs / "edail_hopper_0.01_s0" / "final_eval_200.json").write_text(
        json.dumps({"success_rate": 0.0, "return": 2100.0}))
    out = tmp_path / "r.md"
    rows = aggregate.run([synthetic_runs], out, budgets=[], plots=False, final_episodes=200)
    by = {(r["task"], r["method"]): r for r in rows}
    assert by["maze2d", "edail"]["scores"] == {0: 0.55, 1: 0.75}
    approx(by["maze2d", "edail"]["scored"], 0.65, 0.1, 2)
    assert by["maze2d", "bc"]["scores"] == {1: 0.8}  # seed 0 evaluated itself on 20 episodes only
    assert by["maze2d", "gail"]["scored"] is None and by["hopper", "edail"]["scores"] == {0: 2100.0}
    text = out.read_text()
    assert "| task | method | demos | seeds | final | final, 200 episodes |" in text
    assert "| maze2d | edail | 1% | 3 | 70.0 ± 16.3 | 65.0 ± 10.0 (n=2) |" in text
    assert "| task | method | demos | seed 0 | seed 1 | mean ± std |" in text  # a column for each seed scored
    assert "| maze2d | edail | 1% | 55.0 | 75.0 | 65.0 ± 10.0 |" in text
    assert "| maze2d | gail | 1% | — | — | — |" in text
    assert "| hopper | edail | 1% | 2100.0 | 2100.0 ± 0.0 |" in text
    (synthetic_runs / "edail_maze2d_0.01_s0" / "final_eval_200.json").write_text("{not json")
    with pytest.raises(InputError, match="final_eval_200.json: not an evaluation from recipes/evaluate.py"):
        aggregate.run([synthetic_runs], out, budgets=[], plots=False, final_episodes=200)
    with pytest.raises(InputError, match="final_episodes must be >= 1, got 0"):
        aggregate.run([synthetic_runs], out, budgets=[], plots=False, final_episodes=0)


PAPER_BUDGET_DOCUMENTS = ("README.md", "docs/results.md", "docs/experiments/paper-budgets-maze2d-hopper.md")


@pytest.mark.parametrize("task, episodes", [("maze2d", 200), ("hopper", 50)])
def test_committed_paper_budget_evaluations_give_the_documented_tables(task, episodes, tmp_path):
    """Each method's row of the paper-budget tables (README, docs/results.md, the experiment file) follows from
    the committed ``final_eval_<episodes>.json`` files (BC: its own evaluation on as many episodes) by
    ``aggregate.py --final-episodes``: the per-seed scores (— for a seed not yet run) and their mean ± std."""
    runs = sorted((ROOT / "docs/results/paper_budgets").glob(f"*_{task}_0.01_s*"))
    rows = aggregate.run(runs, tmp_path / "r.md", budgets=[], plots=False, final_episodes=episodes)
    value = (lambda v: f"{v * 100:.1f}") if task == "maze2d" else (lambda v: f"{v:,.0f}")
    unit = " %" if task == "maze2d" else ""
    documents = [(ROOT / name).read_text() for name in PAPER_BUDGET_DOCUMENTS]
    assert {row["method"] for row in rows} >= {"edail", "bc"}
    for row in rows:
        assert row["scores"], row["method"]
        mean, std, _ = row["scored"]
        cells = " | ".join(value(row["scores"][s]) + unit if s in row["scores"] else "—" for s in range(5))
        cells += f" | **{value(mean)} ± {value(std)}{unit}** |"
        for name, text in zip(PAPER_BUDGET_DOCUMENTS, documents):
            assert cells in text, (name, row["method"], cells)


def test_aggregate_docstring_examples_run():
    import doctest

    result = doctest.testmod(aggregate, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 4 and result.failed == 0
