"""Bad input at the boundary: each failure is a one-line message naming the file, key and shapes."""
from __future__ import annotations

import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from edail_trl.data import load_demos, read_demos, validate_demos
from edail_trl.envs import make_env
from edail_trl.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
from edail_common import Config, parse_args, train
from edail_common.config import apply_preset
from edail_common.run_io import load_checkpoint


def write_demos(path: Path, n: int = 8, obs_dim: int = 6, act_dim: int = 2, **changes) -> Path:
    arrays = dict(observation=np.zeros((n, obs_dim), np.float32), action=np.zeros((n, act_dim), np.float32),
                  next_observation=np.zeros((n, obs_dim), np.float32), done=np.zeros(n, bool),
                  episode=np.zeros(n, np.int64), task=np.array("maze2d"))
    arrays.update(changes)
    np.savez(path, **arrays)
    return path


@pytest.fixture(scope="module")
def maze_env():
    env = make_env("maze2d")
    yield env
    env.close()


def test_wrong_observation_dim_names_file_key_and_shapes(tmp_path: Path, maze_env) -> None:
    path = write_demos(tmp_path / "bad.npz", obs_dim=5, next_observation=np.zeros((8, 5), np.float32))
    with pytest.raises(ValueError, match=r"bad\.npz: key 'observation' has shape \[8, 5\] but the env's "
                                         r"observation_spec\['observation'\] expects \[\.\.\., 6\]"):
        load_demos(path, env=maze_env)


def test_wrong_action_dim(tmp_path: Path, maze_env) -> None:
    path = write_demos(tmp_path / "act.npz", act_dim=3)
    with pytest.raises(ValueError, match=r"act\.npz: key 'action' has shape \[8, 3\].*expects \[\.\.\., 2\]"):
        load_demos(path, env=maze_env)


def test_missing_key(tmp_path: Path) -> None:
    path = tmp_path / "nokey.npz"
    np.savez(path, observation=np.zeros((4, 6), np.float32))
    with pytest.raises(ValueError, match=r"nokey\.npz: missing key\(s\) \['action'"):
        read_demos(path)


def test_non_finite_values(tmp_path: Path, maze_env) -> None:
    obs = np.zeros((8, 6), np.float32)
    obs[3, 2] = np.nan
    path = write_demos(tmp_path / "nan.npz", observation=obs)
    with pytest.raises(ValueError, match=r"nan\.npz: key 'observation' has 1 row\(s\) with non-finite values"):
        load_demos(path, env=maze_env)


def test_empty_dataset(tmp_path: Path, maze_env) -> None:
    path = write_demos(tmp_path / "empty.npz", n=0)
    with pytest.raises(ValueError, match=r"empty\.npz: demonstrations are empty"):
        validate_demos(load_demos(path), maze_env, source=str(path))


def test_corrupt_demo_file(tmp_path: Path) -> None:
    path = tmp_path / "corrupt.npz"
    path.write_bytes(b"PK\x03\x04 not really a zip file")
    with pytest.raises(ValueError, match=r"corrupt\.npz: cannot read demonstrations"):
        read_demos(path)


class _Exploit:
    """Unpickling it would create ``target``: the file's existence shows whether code ran."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.touch, (self.target,))


def test_pickled_objects_in_demos_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "evil.npz"
    np.savez(path, observation=np.array([_Exploit(tmp_path / "pwned")], dtype=object), action=np.zeros((1, 2)))
    with pytest.raises(InputError, match=r"evil\.npz: cannot read demonstrations: it holds pickled objects"):
        read_demos(path)
    assert not (tmp_path / "pwned").exists()


def test_malicious_checkpoint_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "evil.pt"
    torch.save({"actor": _Exploit(tmp_path / "pwned")}, path)  # a checkpoint file carrying a callable
    with pytest.raises(InputError, match=r"cannot load checkpoint .*evil\.pt: the file holds objects other than"):
        load_checkpoint(path)
    path.write_bytes(pickle.dumps({"actor": _Exploit(tmp_path / "pwned")}))  # a bare pickle of one
    with pytest.raises(InputError, match=r"cannot load checkpoint .*evil\.pt: the file is corrupt or not a"):
        load_checkpoint(path)
    assert not (tmp_path / "pwned").exists()


def test_corrupt_and_missing_checkpoint(tmp_path: Path) -> None:
    bad = tmp_path / "trunc.pt"
    bad.write_bytes(b"\x00" * 16)
    with pytest.raises(ValueError, match=r"cannot load checkpoint .*trunc\.pt"):
        load_checkpoint(bad)
    with pytest.raises(InputError, match=r"checkpoint .*nope\.pt does not exist"):
        parse_args(Config(), ["--resume", str(tmp_path / "nope.pt")])


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown task 'pong'; valid tasks: fetchpush, fetchpush-v4, maze2d"):
        make_env("pong")
    with pytest.raises(ValueError, match=r"method must be one of edail, drail, drail-positive, diffail, gail, bc"):
        Config.from_flat(method="sqil")


def test_fewer_pairs_than_the_batch_are_drawn_with_replacement(tmp_path: Path, capsys) -> None:
    cfg = apply_preset(Config.from_flat(task="maze2d"), "smoke").replace(output_dir=str(tmp_path),
                              logger="none", progress=False, demo_fraction=0.001)  # 18 pairs < batch 32
    result = train(cfg)
    assert "expert batches are drawn with replacement" in capsys.readouterr().out
    assert np.isfinite(result["eval/return"])



def test_non_finite_loss_stops_with_a_checkpoint(tmp_path: Path, monkeypatch) -> None:
    from edail_trl.objectives import DiscriminatorLoss

    original = DiscriminatorLoss.forward

    def poisoned(self, td):
        out = original(self, td)
        out["loss_discriminator"] = out["loss_discriminator"] * float("nan")
        return out

    monkeypatch.setattr(DiscriminatorLoss, "forward", poisoned)
    cfg = apply_preset(Config.from_flat(task="maze2d"), "smoke").replace(output_dir=str(tmp_path),
                              logger="none", progress=False)
    with pytest.raises(FloatingPointError, match=r"non-finite disc/loss.* at 512 frames; state saved to .*"
                                                 r"nonfinite\.pt"):
        train(cfg)
    assert (tmp_path / cfg.name / "nonfinite.pt").is_file()
    assert not (tmp_path / cfg.name / "checkpoint.pt").exists()


def test_non_finite_observation_in_a_batch_stops_before_the_update(tmp_path: Path, monkeypatch) -> None:
    """A NaN observation reaching the loop (e.g. from a broken normaliser) stops it with a message, before D,
    GAE or PPO see it (it used to surface as a TypeError inside PPOUpdater.update)."""
    from edail_common import loop

    real_make_collector = loop.make_collector

    class PoisonedCollector:
        def __init__(self, collector):
            self.collector = collector

        def __iter__(self):
            for batch in self.collector:
                batch["observation"][..., 0] = float("nan")
                yield batch

        def __getattr__(self, name):
            return getattr(self.collector, name)

    monkeypatch.setattr(loop, "make_collector", lambda *a, **k: PoisonedCollector(real_make_collector(*a, **k)))
    cfg = apply_preset(Config.from_flat(task="maze2d"), "smoke").replace(output_dir=str(tmp_path),
                              logger="none", progress=False)
    with pytest.raises(FloatingPointError, match=r"non-finite observation or action collected at 512 frames; "
                                                 r"state saved to .*nonfinite\.pt"):
        train(cfg)
    assert (tmp_path / cfg.name / "nonfinite.pt").is_file()


@pytest.mark.parametrize("flags, message", [
    # the command line's own errors, reported by tyro (a framed message on stderr, status 2)
    (["--method", "nope"], "invalid choice 'nope' for argument '--method'"),
    (["--progress", "maybe"], "expected a boolean (true/false), got 'maybe'"),
    (["--demo-fraction", "0"], "--demo-fraction must be in (0, 1], got 0.0"),
    (["--bogus", "1"], "Unrecognized options: --bogus"),
    # input errors found after parsing: "<prog>: error: <message>", as argparse writes them
    (["--method", "drail", "--bias", "0.4"], "edail_fetchpush.py: error: --method drail fixes bias = 0.0; drop --bias"),
    (["--resume", "RUN/nope.pt"], "edail_fetchpush.py: error: checkpoint RUN/nope.pt does not exist"),
    (["--resume", "RUN/corrupt.pt"],
     "edail_fetchpush.py: error: cannot load checkpoint RUN/corrupt.pt: the file is corrupt or not a checkpoint"),
    (["--demos", "RUN/corrupt.pt", "--preset", "smoke", "--logger", "none"],
     "edail_fetchpush.py: error: RUN/corrupt.pt: cannot read demonstrations: not a readable .npz file of arrays"),
])
def test_bad_input_ends_with_a_message_status_2_and_no_traceback(tmp_path: Path, flags: list[str],
                                                                  message: str) -> None:
    import subprocess

    (tmp_path / "corrupt.pt").write_bytes(b"\x00" * 16)
    flags = [f.replace("RUN", str(tmp_path)) for f in flags]
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / "edail_fetchpush.py"), *flags,
                          "--output-dir", str(tmp_path / "runs")], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "COLUMNS": "400"})  # tyro frames its messages to the terminal width
    assert out.returncode == 2
    assert message.replace("RUN", str(tmp_path)) in out.stderr
    assert "Traceback" not in out.stderr


# ------------------------------------------------------------------------------ every command's error path
# Each command of the docs, given a missing input file (MISSING) and a corrupt one (CORRUPT, 16 zero bytes under
# the name the command expects): "<prog>: error: <message>" on stderr, status 2, no traceback.
COMMANDS = {
    "evaluate": (["recipes/evaluate.py", "{F}"], "evaluate.py: error:"),
    "export_policy": (["recipes/export_policy.py", "{F}", "{T}/policy.pt"], "export_policy.py: error:"),
    "probe": (["recipes/probe.py", "push_failures", "{F}"], "probe.py push_failures: error:"),
    "screening_summary": (["recipes/screening_summary.py", "{F}"], "screening_summary.py: error:"),
    "compare_logs": (["recipes/compare_logs.py", "{F}", "{F}"], "compare_logs.py: error:"),
    "window_means": (["recipes/window_means.py", "{F}"], "window_means.py: error:"),
    "plot_curves": (["recipes/plot_curves.py", "{F}", "--out", "{T}/c.png"], "plot_curves.py: error:"),
    "aggregate": (["recipes/aggregate.py", "{F}", "--out", "{T}/r.md", "--no-plots"], "aggregate.py: error:"),
    "train_expert": (["recipes/train_expert.py", "--task", "hopper", "--export-from", "{F}", "--out", "{T}/e.pt"],
                     "train_expert.py: error:"),
    "recipe --resume": (["recipes/edail_maze2d.py", "--resume", "{F}"], "edail_maze2d.py: error:"),
    "recipe --demos": (["recipes/edail_maze2d.py", "--demos", "{F}", "--preset", "smoke", "--logger", "none",
                        "--output-dir", "{T}/runs"], "edail_maze2d.py: error:"),
    "make_demos": (["-m", "edail_trl.make_demos", "--export-minari", "maze2d", "--demos", "{F}", "--minari-root",
                    "{T}/minari"], "python -m edail_trl.make_demos: error:"),
    "experts.rl": (["-m", "edail_trl.experts.rl", "--task", "hopper", "--expert", "{F}", "--out", "{T}/d.npz"],
                   "python -m edail_trl.experts.rl: error:"),
    "ant_gait": (["recipes/expert_search/ant_gait.py", "--params", "{F}", "--evaluate", "1"], "ant_gait.py: error:"),
}
SUFFIX = {"screening_summary": ".jsonl", "compare_logs": ".jsonl", "window_means": ".jsonl", "plot_curves": "",
          "aggregate": "", "recipe --demos": ".npz", "make_demos": ".npz", "ant_gait": ".npz"}


def _input(kind: str, name: str, tmp_path: Path) -> Path:
    path = tmp_path / f"input{SUFFIX.get(name, '.pt')}"
    if kind == "corrupt":
        if name in ("plot_curves", "aggregate"):  # a run directory whose log is damaged
            path.mkdir()
            (path / "metrics.jsonl").write_bytes(b"\x00" * 16 + b"\n{")
            (path / "config.json").write_bytes(b"\x00" * 16)
        else:
            path.write_bytes(b"\x00" * 16)
    return path


@pytest.mark.parametrize("kind", ["missing", "corrupt"])
@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_ends_a_bad_input_file_with_one_line(tmp_path: Path, name: str, kind: str) -> None:
    import subprocess

    if name == "make_demos":
        pytest.importorskip("minari", reason="the minari extra is not installed")
    args, prefix = COMMANDS[name]
    path = _input(kind, name, tmp_path)
    argv = [a.replace("{F}", str(path)).replace("{T}", str(tmp_path)) for a in args]
    out = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    line = next(line for line in out.stderr.splitlines() if line.startswith(prefix))
    assert str(path) in line or "no run" in line, line


def test_every_numeric_field_has_a_range() -> None:
    from edail_common.config import NUMERIC_RANGES, RANGE_RULES

    numeric = {k for k, v in Config.from_flat(task="fetchpush").flat().items()
               if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert numeric == set(NUMERIC_RANGES)
    assert set(NUMERIC_RANGES.values()) <= set(RANGE_RULES)


@pytest.mark.parametrize("flat, message", [
    (dict(ppo_lr=-1e-4), "--ppo-lr must be > 0, got -0.0001"),
    (dict(disc_lr=0.0), "--disc-lr must be > 0, got 0.0"),
    (dict(entropy_coeff=-0.1), "--entropy-coeff must be >= 0, got -0.1"),
    (dict(gamma=1.5), "--gamma must be in [0, 1], got 1.5"),
    (dict(ppo_epochs=0), "--ppo-epochs must be > 0, got 0"),
    (dict(seed=-1), "--seed must be >= 0, got -1"),
    (dict(clip_epsilon=float("nan")), "--clip-epsilon must be > 0, got nan"),
    (dict(log_std_init=float("inf")), "--log-std-init must be finite, got inf"),
])
def test_an_out_of_range_value_names_its_flag(flat: dict, message: str) -> None:
    with pytest.raises(InputError) as err:
        Config.from_flat(task="fetchpush", **flat)
    assert str(err.value) == message


def test_a_non_numeric_demo_array_is_refused(tmp_path: Path) -> None:
    path = write_demos(tmp_path / "text.npz", observation=np.full((8, 6), "a"))
    with pytest.raises(InputError, match=r"text\.npz: key 'observation' has dtype <U1; demonstrations must be"):
        load_demos(path)


def test_resume_from_a_policy_file_says_what_it_was_given(tmp_path: Path) -> None:
    from edail_trl import save_policy
    from edail_trl.normalization import FrozenObservationNorm
    from edail_trl.policies import make_actor_critic

    actor, _ = make_actor_critic(6, 2, hidden=8)
    norm = FrozenObservationNorm(torch.zeros(6), torch.ones(6))
    save_policy(tmp_path / "policy.pt", actor.state_dict(), norm, hidden=8, task="maze2d")
    with pytest.raises(InputError, match=r"policy\.pt is a policy file .*not a run's checkpoint: resume from "
                                         r"<run>/checkpoint\.pt or final\.pt"):
        parse_args(Config(), ["--resume", str(tmp_path / "policy.pt")])


def test_an_output_directory_that_cannot_be_made_fails_before_any_work(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a directory")
    cfg = apply_preset(Config.from_flat(task="maze2d"), "smoke").replace(output_dir=str(tmp_path / "file" / "runs"),
                                                                         logger="none", progress=False)
    with pytest.raises(InputError, match=r"cannot write the run directory .*file/runs/.*\(--output-dir\)"):
        train(cfg)
