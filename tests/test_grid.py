"""The method table, the grid runner (planning / skip / resume / failures with a fake recipe) and the aggregation
(on synthetic metrics.jsonl files with hand-computed means and stds)."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

import aggregate
import grid
import plot_curves
import window_means
from edail_common.config import Config
from edail_common.methods import METHODS, apply_method, build_discriminator, method_spec
from edail_trl.discriminators import DiffAILDiscriminator, DiffusionDiscriminator, MLPLogitDiscriminator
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
        "diffail": (False, 0.0, "all", DiffAILDiscriminator),
        "gail": (False, 0.0, "all", MLPLogitDiscriminator),
        "edail-explore-only": (True, 0.0, "below_tau", DiffusionDiscriminator),
        "edail-asym-only": (False, 0.4, "all", DiffusionDiscriminator),
    }
    assert set(METHODS) == {*expect, "bc"}
    for name, (explo, bias, neg, cls) in expect.items():
        cfg = apply_method(Cfg(name))
        assert (cfg.edail.exploratory, cfg.edail.bias, cfg.edail.negatives) == (explo, bias, neg), name
        assert apply_method(cfg) == cfg  # idempotent (resume)
        assert type(build_discriminator(METHODS[name], cfg, 4, 2)) is cls
        assert METHODS[name].trainer == "adversarial" and METHODS[name].paper
    assert METHODS["bc"].trainer == "bc" and build_discriminator(METHODS["bc"], Cfg("bc"), 4, 2) is None
    assert apply_method(Cfg(bias=3.0)).edail.bias == 3.0  # edail keeps --bias (sweeps)
    diffail = build_discriminator(METHODS["diffail"], Cfg(), 4, 2)
    assert diffail.alpha_bar.numel() == 10  # T = 10
    with pytest.raises(ValueError, match="unknown method 'sac'"):
        method_spec("sac")


@pytest.mark.parametrize("name", [m for m in METHODS if METHODS[m].trainer == "adversarial"])
def test_each_adversarial_method_composes_one_update_and_reward(name):
    """One discriminator step and one reward computation from the library pieces the spec names."""
    torch.manual_seed(0)
    spec, cfg = METHODS[name], apply_method(Cfg(name))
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


# ---- grid runner ------------------------------------------------------------------------------------------------

FAKE_RECIPE = textwrap.dedent('''
    """A stand-in recipe: writes what a real run writes; method 'bad' fails."""
    import argparse, json, signal, sys, time
    from pathlib import Path
    p = argparse.ArgumentParser()
    for flag in ("--task", "--method", "--seed", "--demo-fraction", "--total-frames", "--output-dir", "--run-name",
                 "--logger", "--progress", "--resume", "--bias", "--eval-interval"):
        p.add_argument(flag)
    a = p.parse_args()
    run = Path(a.output_dir) / a.run_name
    run.mkdir(parents=True, exist_ok=True)
    def stop(*_):
        (run / "checkpoint.pt").write_text("x")
        print("stopped with a checkpoint", flush=True)
        sys.exit(0)
    if a.method in ("early", "slow"):  # the loop's graceful stop: checkpoint.pt, exit 0, no final.pt
        signal.signal(signal.SIGTERM, stop)  # before "start" is traced: the tests signal once they see it
    trace = Path(a.output_dir) / "trace.txt"
    with trace.open("a") as fh:
        fh.write(f"start {a.run_name}\\n")
    print("hello from", a.run_name, "resume" if a.resume else "fresh", flush=True)
    if a.method in ("early", "slow"):
        time.sleep(60 if a.method == "slow" else 0.1)
        stop()
    # concurrency, observed without clocks: each run marks itself live and records how many runs it sees
    # live; it waits (for at most 20 s, the lone last run) until it has seen a second one
    live = Path(a.output_dir) / "live"
    live.mkdir(exist_ok=True)
    (live / a.run_name).write_text("x")
    seen = 0
    for _ in range(200):
        seen = max(seen, len(list(live.iterdir())))
        if seen >= 2:
            break
        time.sleep(0.1)
    with trace.open("a") as fh:
        fh.write(f"saw {a.run_name} {seen}\\n")
    (live / a.run_name).unlink()
    if a.method == "bad":
        print("boom", file=sys.stderr)
        sys.exit(3)
    (run / "config.json").write_text(json.dumps(dict(task=a.task, method=a.method, seed=int(a.seed),
                                                     demo_fraction=float(a.demo_fraction))))
    (run / "metrics.jsonl").write_text(json.dumps({"frames": int(a.total_frames), "eval/success_rate": 1.0}) + "\\n")
    (run / "final.pt").write_text("x")
''')


@pytest.fixture
def fake_recipe(tmp_path):
    path = tmp_path / "fake_recipe.py"
    path.write_text(FAKE_RECIPE)
    return "{python} " + str(path) + " --task {task}"


def test_plan_names_commands_and_states(tmp_path):
    out = tmp_path / "grid"
    (out / "edail_maze2d_0.01_s1").mkdir(parents=True)
    (out / "edail_maze2d_0.01_s1" / "final.pt").write_text("x")
    (out / "gail_maze2d_0.01_s0").mkdir(parents=True)
    (out / "gail_maze2d_0.01_s0" / "checkpoint.pt").write_text("x")
    runs = grid.plan(["maze2d", "fetchpush"], ["edail", "gail"], [0.01], [0, 1], total_frames=1000,
                     output_dir=out, extra=["--preset", "smoke"])
    assert [r.name for r in runs[:4]] == ["edail_maze2d_0.01_s0", "edail_maze2d_0.01_s1",
                                          "gail_maze2d_0.01_s0", "gail_maze2d_0.01_s1"]
    assert len(runs) == 8 and len({r.name for r in runs}) == 8
    states = {r.name: r.state for r in runs}
    assert states["edail_maze2d_0.01_s1"] == "done" and states["gail_maze2d_0.01_s0"] == "resume"
    assert sum(s == "new" for s in states.values()) == 6
    cmd = runs[0].cmd
    assert cmd[0] == sys.executable and cmd[1] == str(ROOT / "recipes" / "edail_maze2d.py")
    flags = dict(zip(cmd[2::2], cmd[3::2]))
    assert flags == {"--method": "edail", "--seed": "0", "--demo-fraction": "0.01", "--total-frames": "1000",
                     "--output-dir": str(out), "--run-name": "edail_maze2d_0.01_s0", "--logger": "csv",
                     "--progress": "false", "--preset": "smoke"}
    resume = next(r for r in runs if r.state == "resume").cmd
    assert resume[-2:] == ["--resume", str(out / "gail_maze2d_0.01_s0" / "checkpoint.pt")]
    swept = grid.plan(["maze2d"], ["edail"], [0.1], [0], total_frames=10, output_dir=out, biases=[0.4, 3])
    assert [r.name for r in swept] == ["edail_maze2d_0.1_b0.4_s0", "edail_maze2d_0.1_b3_s0"]
    assert swept[1].cmd[-2:] == ["--bias", "3"]


def test_dry_run_runs_nothing(tmp_path, fake_recipe, capsys):
    out = tmp_path / "grid"
    rc = grid.main(["--tasks", "maze2d", "--methods", "edail", "bc", "--seeds", "0", "1", "--total-frames", "1e3",
                    "--output-dir", str(out), "--recipe-cmd", fake_recipe, "--dry-run", "--", "--eval-interval", "5"])
    text = capsys.readouterr().out
    assert rc == 0 and not out.exists()
    assert "4 runs: 0 done, 0 to resume, 4 new" in text and "--eval-interval 5" in text
    assert "--total-frames 1000" in text


def test_grid_runs_in_parallel_skips_resumes_and_survives_a_failure(tmp_path, fake_recipe, capsys):
    out = tmp_path / "grid"
    (out / "good_maze2d_0.01_s1").mkdir(parents=True)
    (out / "good_maze2d_0.01_s1" / "checkpoint.pt").write_text("x")
    args = ["--tasks", "maze2d", "--methods", "good", "bad", "--seeds", "0", "1", "--total-frames", "100",
            "--output-dir", str(out), "--recipe-cmd", fake_recipe, "--jobs", "2"]
    assert grid.main(args) == 1  # one method fails: reported, the others still ran
    text = capsys.readouterr().out
    assert "4 runs: 2 ok, 0 skipped, 2 failed" in text and "boom" in text
    for seed in (0, 1):
        assert (out / f"good_maze2d_0.01_s{seed}" / "final.pt").exists()
        assert "boom" in (out / f"bad_maze2d_0.01_s{seed}" / "log.txt").read_text()
    log = (out / "good_maze2d_0.01_s1" / "log.txt").read_text()
    assert "resume: " in log and "hello from good_maze2d_0.01_s1 resume" in log
    assert "hello from good_maze2d_0.01_s0 fresh" in (out / "good_maze2d_0.01_s0" / "log.txt").read_text()
    # at most --jobs runs at a time, and they did overlap (the runs' own counts of live runs, no clocks)
    seen = [int(line.split()[2]) for line in (out / "trace.txt").read_text().splitlines() if line.startswith("saw")]
    assert len(seen) == 4 and max(seen) == 2
    # second call: the finished runs are skipped, the failed ones tried again
    assert grid.main(args) == 1
    text = capsys.readouterr().out
    assert "4 runs: 0 ok, 2 skipped, 2 failed" in text


def test_a_run_that_stops_early_is_incomplete_and_resumed_next_time(tmp_path, fake_recipe, capsys):
    out = tmp_path / "grid"
    args = ["--tasks", "maze2d", "--methods", "early", "--total-frames", "100", "--output-dir", str(out),
            "--recipe-cmd", fake_recipe]
    assert grid.main(args) == 1
    assert "1 runs: 0 ok, 0 skipped, 0 failed, 1 incomplete" in capsys.readouterr().out
    assert grid.plan(["maze2d"], ["early"], [0.01], [0], total_frames=100, output_dir=out,
                     recipe_cmd=fake_recipe)[0].state == "resume"


def test_ctrl_c_asks_every_running_run_to_checkpoint_once(tmp_path, fake_recipe):
    """SIGINT to the grid: each child gets one SIGTERM (the loop's graceful stop) and checkpoints."""
    out = tmp_path / "grid"
    argv = [str(ROOT / "recipes" / "grid.py"), "--tasks", "maze2d", "--methods", "slow", "--seeds", "0", "1", "2",
            "--jobs", "2", "--total-frames", "100", "--output-dir", str(out), "--recipe-cmd", fake_recipe]
    # A shell's background job (`make test &`, nohup) inherits SIGINT as *ignored*, and Python then never
    # installs its KeyboardInterrupt handler: the grid gets Python's own handler back first, as in a terminal
    # (in the child itself, not with preexec_fn between fork and exec of this multi-threaded process).
    start = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
             f"sys.argv = {argv!r}; runpy.run_path(sys.argv[0], run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", start], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    trace = out / "trace.txt"
    deadline = time.monotonic() + 60
    while not (trace.exists() and trace.read_text().count("start") == 2):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    text, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, text
    assert "2 interrupted" in text
    for seed in (0, 1):
        run = out / f"slow_maze2d_0.01_s{seed}"
        assert (run / "checkpoint.pt").exists() and not (run / "final.pt").exists()
        assert "stopped with a checkpoint" in (run / "log.txt").read_text()
    assert not (out / "slow_maze2d_0.01_s2").exists()  # never started


def test_unknown_recipe_is_an_error(capsys):
    with pytest.raises(SystemExit):
        grid.main(["--tasks", "nope", "--total-frames", "10"])
    assert "no recipe for ['nope']" in capsys.readouterr().err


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
    assert window_means.window_means(window_means.read_rows(tmp_path / "a"), "train/success_rate", 200) == \
        pytest.approx({0: 0.05, 1: 0.4})
    table = window_means.main([str(tmp_path / "a"), str(tmp_path / "b" / "metrics.jsonl.gz"), "--window", "200"])
    assert table.splitlines()[0] == "| run | 0–0.0002M | 0.0002–0.0004M | 0.0004–0.0006M |"
    assert "| a | 5.0 | 40.0 | – |" in table and "| b | 5.0 | 40.0 | 100.0 |" in table
    assert table in capsys.readouterr().out
    frames, values = plot_curves.read_curve(tmp_path / "b", "train/success_rate")  # the curves read .gz too
    assert frames.tolist() == [0, 150, 199, 250, 390, 420] and values[-1] == 1.0
    (tmp_path / "edail_maze2d_0.01_s2").mkdir()
    (tmp_path / "edail_maze2d_0.01_s2" / "metrics.jsonl").write_text(text)
    assert plot_curves.group_name(tmp_path / "edail_maze2d_0.01_s2") == "edail_maze2d_0.01"
    assert plot_curves.group_name(tmp_path / "edail_maze2d_0.01_s2" / "metrics.jsonl") == "edail_maze2d_0.01"
    assert plot_curves.group_name(tmp_path / "edail_fetchpush_0.01_s3_bootsucc_5e6") == "edail_fetchpush_0.01_bootsucc_5e6"
    assert plot_curves.group_name(tmp_path / "edail_fetchpush_0.01_smoke_s1") == "edail_fetchpush_0.01_smoke"


def test_window_means_docstring_example_runs():
    import doctest

    result = doctest.testmod(window_means)
    assert result.attempted > 0 and result.failed == 0


def test_window_means_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="holds neither metrics.jsonl nor metrics.jsonl.gz"):
        window_means.read_rows(tmp_path)
    with pytest.raises(ValueError, match="window must be positive, got 0"):
        window_means.window_means([], "m", 0)
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"frames": 1, "disc/d_expert": 0.5, "train/x": 1.0}) + "\n")
    with pytest.raises(ValueError, match="no run logged the metric 'disc/size'; their disc/ metrics: disc/d_expert$"):
        window_means.main([str(tmp_path), "--metric", "disc/size"])
    # a live run's half-written last row is skipped; anything else that is not JSON is an error naming the line
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"frames": 1, "m": 0.5}) + "\n" + '{"frames": 2, "m"')
    assert window_means.read_rows(tmp_path) == [{"frames": 1, "m": 0.5}]
    (tmp_path / "train.log").write_text("UserWarning: something\n" + json.dumps({"frames": 1}) + "\n")
    with pytest.raises(ValueError, match=r"train.log:1 is not a JSON row of a metrics log \(Expecting value\)"):
        window_means.read_rows(tmp_path / "train.log")
