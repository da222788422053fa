"""Demonstrations as Minari datasets: export ours, train from a local one, refuse a mismatched one."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

minari = pytest.importorskip("minari", reason="the minari extra is not installed (pip install '.[minari]')")
pytest.importorskip("h5py", reason="the minari extra's HDF5 backend is not installed")

from edail_common import Config, parse_args, train  # noqa: E402
from edail_common.config import apply_preset  # noqa: E402

from edail_trl.data import load_demos, read_demos  # noqa: E402
from edail_trl.envs import make_gym_env  # noqa: E402
from edail_trl.errors import InputError  # noqa: E402
from edail_trl.make_demos import export_minari  # noqa: E402
from edail_trl.minari_io import episode_bounds, minari_module, write_minari_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def minari_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    monkeypatch.setenv("TQDM_DISABLE", "1")
    return root


def test_export_then_import_gives_exactly_our_pairs(minari_root: Path) -> None:
    name = export_minari("maze2d")
    assert name == "minari:edail_trl/maze2d/expert-v0"
    back, ours = load_demos(name), load_demos("maze2d")
    for key in ("observation", "action", ("next", "observation"), "episode"):
        assert torch.equal(back[key], ours[key]), key
    # done comes back True at every episode's last step; ours is False only where the recording was cut
    arrays = read_demos("maze2d")
    last = np.zeros(len(arrays["done"]), dtype=bool)
    last[[end - 1 for _, end in episode_bounds(arrays["episode"])]] = True
    assert np.array_equal(back["next", "done"].squeeze(-1).numpy(), last)
    assert not arrays["done"][~last].any()
    dataset = minari.load_dataset("edail_trl/maze2d/expert-v0")
    assert dataset.total_episodes == len(episode_bounds(arrays["episode"]))
    assert dataset.observation_space == make_gym_env("maze2d").observation_space
    assert "make_gym_env('maze2d')" in dataset.storage.metadata["description"]


def test_exporting_over_an_existing_dataset_is_refused(minari_root: Path) -> None:
    export_minari("maze2d")
    with pytest.raises(InputError, match="exists already"):
        export_minari("maze2d")


def _record(task: str, dataset_id: str, episodes: int = 4, steps: int = 40) -> None:
    """A dataset recorded from the task's own gymnasium env with random actions, as a user would record one."""
    from minari.data_collector import EpisodeBuffer

    env = make_gym_env(task)
    buffers = []
    for k in range(episodes):
        obs, _ = env.reset(seed=k)
        observations, actions, terms, truncs = [obs], [], [], []
        for t in range(steps):
            action = env.action_space.sample()
            obs, _, term, trunc, _ = env.step(action)
            observations.append(obs), actions.append(action), terms.append(term), truncs.append(trunc or t == steps - 1)
            if term or trunc:
                break
        buffers.append(EpisodeBuffer(id=k, observations=np.stack(observations), actions=np.stack(actions),
                                     rewards=np.zeros(len(actions)), terminations=np.array(terms),
                                     truncations=np.array(truncs)))
    minari.create_dataset_from_buffers(dataset_id, buffers, observation_space=env.observation_space,
                                       action_space=env.action_space, algorithm_name="random", author="test")


def _smoke(tmp_path: Path, demos: str) -> Config:
    cfg = apply_preset(Config.from_flat(task="maze2d"), "smoke")
    return cfg.replace(demos=demos, demo_fraction=1.0, output_dir=str(tmp_path / "runs"), run_name="minari",
                       logger="none", progress=False)


def test_a_recorded_dataset_trains_the_smoke_preset(minari_root: Path, tmp_path: Path) -> None:
    _record("maze2d", "test/maze2d-random-v0")
    result = train(_smoke(tmp_path, "minari:test/maze2d-random-v0"))
    assert "eval/success_rate" in result
    assert (tmp_path / "runs" / "minari" / "final.pt").is_file()


def test_a_dataset_recorded_with_the_data_collector_trains(minari_root: Path, tmp_path: Path) -> None:
    pytest.importorskip("jax", reason="minari.DataCollector needs minari's create extra (jax)")
    env = minari.DataCollector(make_gym_env("maze2d"))
    for k in range(3):
        env.reset(seed=k)
        for _ in range(40):
            *_, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                break
    env.create_dataset(dataset_id="test/maze2d-collector-v0", algorithm_name="random", author="test")
    assert load_demos("minari:test/maze2d-collector-v0").batch_size[0] > 0
    train(_smoke(tmp_path, "minari:test/maze2d-collector-v0"))


def test_a_dataset_of_another_task_is_refused_with_one_line(minari_root: Path, tmp_path: Path) -> None:
    _record("hopper", "test/hopper-random-v0", episodes=2, steps=10)
    out = subprocess.run([sys.executable, "recipes/edail_maze2d.py", "--preset", "smoke", "--demos",
                          "minari:test/hopper-random-v0", "--output-dir", str(tmp_path / "runs"), "--logger", "none"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert re.search(r"edail_maze2d.py: error: minari:test/hopper-random-v0: key 'observation' has shape \[\d+, 11\] "
                     r"but the env's observation_spec\['observation'\] expects \[\.\.\., 6\]", out.stderr), out.stderr


def test_a_missing_dataset_names_the_root(minari_root: Path) -> None:
    with pytest.raises(InputError, match=r"minari:nobody/nothing-v0: cannot load a local Minari dataset under .*minari"):
        load_demos("minari:nobody/nothing-v0")


def test_without_minari_installed_the_message_says_how(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari now raises ImportError
    with pytest.raises(InputError, match=r"pip install 'edail_trl\[minari\]'"):
        minari_module()


def test_a_dict_observation_space_is_refused(minari_root: Path) -> None:
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    space = gym.spaces.Dict({"observation": gym.spaces.Box(-1, 1, (2,), np.float32)})
    obs = {"observation": np.zeros((3, 2), np.float32)}
    buffer = EpisodeBuffer(id=0, observations=obs, actions=np.zeros((2, 1), np.float32), rewards=np.zeros(2),
                           terminations=np.array([False, True]), truncations=np.array([False, False]))
    minari.create_dataset_from_buffers("test/dict-v0", [buffer], observation_space=space,
                                       action_space=gym.spaces.Box(-1, 1, (1,), np.float32), algorithm_name="x",
                                       author="test")
    with pytest.raises(InputError, match="only flat Box spaces can be read"):
        load_demos("minari:test/dict-v0")


def test_torchrl_0_14s_local_minari_reader_still_returns_zeros(minari_root: Path, tmp_path: Path) -> None:
    """Why minari_io reads episodes with Minari itself. When this fails, TorchRL's reader works: use it."""
    from torchrl.data.datasets.minari_data import MinariExperienceReplay

    export_minari("maze2d")
    rb = MinariExperienceReplay("edail_trl/maze2d/expert-v0", batch_size=4, root=tmp_path / "torchrl",
                                load_from_local_minari=True)
    data = rb[:]
    assert data.batch_size[0] == len(read_demos("maze2d")["action"])
    assert not data["observation"].any() and not data["action"].any()


def test_write_keeps_episode_ends_as_terminations_or_truncations(minari_root: Path) -> None:
    import gymnasium as gym

    arrays = {"observation": np.arange(5, dtype=np.float32)[:, None], "action": np.zeros((5, 1), np.float32),
              "next_observation": np.arange(1, 6, dtype=np.float32)[:, None],
              "done": np.array([False, True, False, False, False]), "episode": np.array([0, 0, 1, 1, 1])}
    box = gym.spaces.Box(-10, 10, (1,), np.float32)
    write_minari_dataset("test/ends-v0", arrays, observation_space=box, action_space=box, time_limit=3,
                         description="d", algorithm_name="a")
    episodes = list(minari.load_dataset("test/ends-v0").iterate_episodes())
    assert [e.terminations.tolist() for e in episodes] == [[False, True], [False, False, False]]
    assert [e.truncations.tolist() for e in episodes] == [[False, False], [False, False, True]]  # cut at the end
    assert episodes[1].observations[:, 0].tolist() == [2.0, 3.0, 4.0, 5.0]
