"""``--device``: the learner on its device, the envs and collection on the CPU, every crossing in
``edail_common.devices``. On a CPU-only machine the learner's device is the CPU; ``benchmarks/gpu_check.sh`` runs
this file on a GPU, where the ``cuda`` cases run too."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from edail_common.build import build_components, expert_pairs, make_collector, make_envs, reseed_collector
from edail_common.config import Config, apply_preset, parse_args
from edail_common.devices import (CPU, acting_policy, collector_devices, learner_device, misplaced_tensors,
                                  state_tensors, sync_collector_policy, to_learner)
from edail_common.loop import imitation_update
from edail_common.run_io import load_checkpoint

from edail_trl.errors import InputError
from edail_trl.policies import make_actor_critic

CUDA = torch.cuda.is_available()
DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not CUDA, reason="no CUDA device here"))]


def test_auto_is_cuda_when_available_else_the_cpu() -> None:
    assert learner_device("cpu") == CPU
    assert learner_device("auto") == (torch.device("cuda") if CUDA else CPU)


@pytest.mark.skipif(CUDA, reason="a CUDA device is available here")
def test_cuda_without_a_gpu_is_a_one_line_error() -> None:
    with pytest.raises(InputError, match=r"device cuda: no CUDA device is available here .* --device cpu"):
        learner_device("cuda")


def test_an_unknown_device_is_refused() -> None:
    with pytest.raises(InputError, match="device must be one of auto, cpu, cuda, got 'tpu'"):
        learner_device("tpu")
    with pytest.raises(SystemExit):  # the flag's own choices, before any work
        parse_args(Config.from_flat(task="fetchpush"), ["--device", "tpu"])


def test_on_the_cpu_every_crossing_is_the_identity() -> None:
    actor, _ = make_actor_critic(3, 2)
    batch = TensorDict(observation=torch.zeros(4, 3), batch_size=[4])
    assert to_learner(batch, CPU) is batch
    assert acting_policy(actor) is actor
    assert collector_devices(actor) == {}
    sync_collector_policy(object(), actor)  # no collector call: it acts with ``actor`` itself


def test_an_actor_off_the_cpu_gets_a_cpu_copy_to_act_and_cpu_batches() -> None:
    actor, _ = make_actor_critic(3, 2)
    actor = actor.to("meta")  # a device other than the CPU, without a GPU
    assert collector_devices(actor) == {"env_device": CPU, "policy_device": CPU, "storing_device": CPU}

    class Collector:
        synced = 0

        def update_policy_weights_(self) -> None:
            self.synced += 1

    collector = Collector()
    sync_collector_policy(collector, actor)
    assert collector.synced == 1


def test_the_walk_reports_a_tensor_off_the_device_but_not_adams_step() -> None:
    layer = torch.nn.Linear(2, 2)
    optim = torch.optim.Adam(layer.parameters())
    layer(torch.ones(1, 2)).sum().backward()
    optim.step()
    assert misplaced_tensors({"layer": layer, "optim": optim}, CPU) == []
    assert [p for p, _ in state_tensors(optim.state_dict())][:1] == ["state.0.step"]
    stray = TensorDict(x=torch.zeros(1, device="meta"), batch_size=[])
    assert misplaced_tensors({"layer": layer, "stray": stray}, CPU) == ["stray.x (meta)"]


def _updated_components(device: str, tmp_path: Path):
    """The components of a smoke FetchPush run on ``device`` after two iterations (every buffer filled,
    both optimisers stepped), its expert set, and the collector's config."""
    cfg = apply_preset(Config.from_flat(task="fetchpush"), "smoke").replace(
        tau_min=0.0, device=device, eval_episodes=1, output_dir=str(tmp_path), logger="none", progress=False)
    torch.manual_seed(0)
    train_env, vecnorm, eval_env, _ = make_envs(cfg)
    eval_env.close()
    dev = learner_device(device)
    comps = build_components(cfg, train_env.observation_spec["observation"].shape[-1],
                             train_env.action_spec.shape[-1], train_env.action_spec, dev)
    expert = expert_pairs(cfg).to(dev)
    collector = make_collector(cfg, train_env, comps.actor, vecnorm)
    reseed_collector(cfg, collector, cfg.seed, running=False)
    try:
        for i, batch in zip(range(2), collector):
            batch = to_learner(batch, dev)
            assert {t.device for t in batch.values(include_nested=True, leaves_only=True)} == {dev}
            imitation_update(cfg, comps, batch, expert, vecnorm, (i + 1) * batch.numel())
            sync_collector_policy(collector, comps.actor)
    finally:
        collector.shutdown()
    return cfg, comps, expert


@pytest.mark.parametrize("device", DEVICES)
def test_every_learner_piece_is_on_the_device_after_build_update_and_restore(tmp_path: Path, device: str) -> None:
    cfg, comps, expert = _updated_components(device, tmp_path)
    dev = learner_device(device)
    pieces = {**comps.stateful(), "expert": expert}
    # the walk sees every piece's tensors (so a piece added later is walked too) ...
    walked = {path.split(".")[0] for path, _ in state_tensors({k: v if isinstance(v, TensorDict) else v.state_dict()
                                                               for k, v in pieces.items()})}
    assert walked == set(pieces)
    assert len(comps.split) > 0 and comps.ppo.num_updates == 2
    # ... and finds all of them on the learner's device
    assert misplaced_tensors(pieces, dev) == []
    # a checkpoint of them, read with map_location="cpu", restores onto the device
    path = tmp_path / "state.pt"
    torch.save({k: v.state_dict() for k, v in comps.stateful().items()}, path)
    saved = load_checkpoint(path)
    _, fresh, _ = _updated_components(device, tmp_path / "fresh")
    for key, obj in fresh.stateful().items():
        obj.load_state_dict(saved[key])
    assert misplaced_tensors(fresh.stateful(), dev) == []
    assert len(fresh.split) == len(comps.split)
    assert torch.equal(fresh.split.contents()["observation"].cpu(), comps.split.contents()["observation"].cpu())
