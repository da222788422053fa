"""The benchmarks run on a tiny budget, and what they compare is what they claim (no timed assertions)."""
from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

import throughput
from edail_common import Config, parse_args, train
from edail_common.config import apply_preset

from edail_trl.policies import make_actor_critic
from edail_trl.ppo import PPOUpdater


def _run(args: list[str], timeout: int = 600) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_throughput_runs_on_a_tiny_budget(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    _run(["benchmarks/throughput.py", "--preset", "smoke", "--num-envs", "4", "--frames-per-batch", "256",
          "--frames", "256", "--collector", "sync,async:1", "--device", "cpu,auto", "--json", str(path)])
    out = json.loads(path.read_text())
    for key in ("raw_fps", "collect_fps", "ppo_fps", "edail_fps"):
        assert out[key] > 0, key
    assert out["collector"] == "sync" and set(out["modes"]) == {"sync", "async:1"}
    for mode in out["modes"].values():
        assert mode["collect_over_raw"] > 0 and mode["edail_time_per_frame_over_ppo"] > 0
    assert out["machine"]["cpus"] >= 1 and len(out["machine"]["loadavg"]) == 3
    # worker CPU is accounted for the multi-process collectors only
    assert out["blocks"]["collect[sync]"]["worker_cpu_ms_per_frame"] == 0
    assert out["blocks"]["collect[async:1]"]["worker_cpu_ms_per_frame"] > 0
    # the learner's second device times (c) and (d) again, under its own keys
    assert out["devices"] == ["cpu", "auto"] and out["blocks"]["edail[sync@auto]"]["fps"] > 0


def test_memory_runs_on_a_tiny_budget(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    _run(["benchmarks/memory.py", "--preset", "smoke", "--frames", "2048", "--interval", "0.2", "--json", str(path)])
    out = json.loads(path.read_text())
    assert out["iterations"] == 4 and out["peak_rss_total_mb"] > 0 and out["samples"]
    assert out["buffer_size_max"] <= out["explore_capacity"]


def test_score_matching_benchmark_runs_on_a_tiny_grid(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    _run(["benchmarks/score_matching.py", "--states", "8", "--grid", "5", "--pass-rows", "16", "4", "--repeats", "2",
          "--json", str(path)])
    out = json.loads(path.read_text())
    assert set(out["seconds"]) == {"16", "4"} and all(len(v["all"]) == 2 for v in out["seconds"].values())


def test_projection_model() -> None:
    assert throughput.projected_seconds("sync", 3.0, []) == 3.0
    assert throughput.projected_seconds("multisync", 1.0, [2.0, 2.0]) == 3.0  # parallel collection, then update
    assert throughput.projected_seconds("async", 1.0, [3.0]) == 3.0  # overlapped: the slower side
    assert throughput.projected_seconds("async", 2.0, [3.0, 3.0]) == 4.0  # bounded by total work / 2 cores


def _batch(n_envs: int = 4, steps: int = 64, obs_dim: int = 5, act_dim: int = 2) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    done = torch.rand(n_envs, steps, 1, generator=g) < 0.05
    return TensorDict({
        "observation": torch.randn(n_envs, steps, obs_dim, generator=g),
        "action": torch.randn(n_envs, steps, act_dim, generator=g),
        "action_log_prob": -torch.rand(n_envs, steps, generator=g),
        "next": {"observation": torch.randn(n_envs, steps, obs_dim, generator=g),
                 "reward": torch.randn(n_envs, steps, 1, generator=g), "done": done, "terminated": done.clone()},
    }, batch_size=[n_envs, steps])


@pytest.mark.parametrize("epochs,minibatches", [(3, 8), (2, 7)])
def test_ppo_minibatch_loop_matches_the_replay_buffer_version(epochs: int, minibatches: int) -> None:
    """PPOUpdater's sampler over the flat batch = the previous TensorDictReplayBuffer loop: same numbers, same RNG."""
    torch.manual_seed(0)
    actor, critic = make_actor_critic(5, 2, hidden=16)
    kw = dict(epochs=epochs, num_minibatches=minibatches, lr=1e-3, total_updates=10, entropy_coeff=1e-3,
              bootstrap_truncation=True)  # the batch has no ("next", "truncated")
    new = PPOUpdater(copy.deepcopy(actor), copy.deepcopy(critic), **kw)
    old = PPOUpdater(copy.deepcopy(actor), copy.deepcopy(critic), **kw)
    batch = _batch()
    results = []
    for ppo, fn in ((new, new.update), (old, lambda b: throughput.legacy_ppo_update(old, b))):
        torch.manual_seed(1)
        metrics = [fn(batch.clone()) for _ in range(2)]
        results.append(([p.detach().clone() for p in ppo.parameters()], metrics, torch.rand(4)))
    (p_new, m_new, r_new), (p_old, m_old, r_old) = results
    assert all(torch.equal(a, b) for a, b in zip(p_new, p_old))
    for a, b in zip(m_new, m_old):
        assert {k: a[k] for k in b} == b
    assert torch.equal(r_new, r_old)  # the same number of draws from the global RNG


@pytest.mark.parametrize("collector", ["multisync", "async"])
def test_multiprocess_collectors_train_and_resume(tmp_path: Path, collector: str) -> None:
    cfg = apply_preset(Config.from_flat(task="fetchpush"), "smoke").replace(output_dir=str(tmp_path / "a"),
                              logger="none", progress=False, collector=collector, num_envs=4,
                              collector_workers=2 if collector == "multisync" else 1, total_frames=1536,
                              checkpoint_interval=1024, keep_checkpoints=True)
    train(cfg)
    rows = [json.loads(line) for line in (tmp_path / "a" / cfg.name / "metrics.jsonl").read_text().splitlines()]
    assert [r["frames"] for r in rows if "time/fps" in r] == [512, 1024, 1536]
    ckpt = tmp_path / "a" / cfg.name / "checkpoint_1024.pt"
    state = torch.load(ckpt, weights_only=False)
    assert int(state["vecnorm"]["_extra_state"]["count.-|-.observation"]) >= 1024  # the workers' updates
    resumed = parse_args(Config(), ["--resume", str(ckpt), "--output-dir", str(tmp_path / "b")])
    assert resumed.env.collector == collector
    train(resumed)
    rows = [json.loads(line) for line in (tmp_path / "b" / cfg.name / "metrics.jsonl").read_text().splitlines()]
    assert [r["frames"] for r in rows if "time/fps" in r] == [1536]


def test_the_gpu_check_script_parses() -> None:
    out = subprocess.run(["bash", "-n", "benchmarks/gpu_check.sh"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
