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
    with pytest.raises(ValueError, match=r"method must be one of edail, drail, diffail, gail, bc"):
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
    (["--demo-fraction", "0"], "demo_fraction must be in (0, 1], got 0.0"),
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
