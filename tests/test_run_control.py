"""RunControl, the run management around train()'s iteration, driven by hand without envs or networks: the
evaluation schedule, the checkpoint cadence, the report hook, the stops and resume."""
from __future__ import annotations

import json
import math
import signal
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from edail_common.build import ENV_SEED_STRIDE
from edail_common.config import Config
from edail_common.run_control import RunControl
from edail_trl.normalization import StableVecNorm


def config(tmp_path: Path, **overrides) -> Config:
    base = dict(output_dir=str(tmp_path), logger="none", progress=False, total_frames=5000, eval_interval=2000,
                checkpoint_interval=1500, run_name="rc")
    return Config.from_flat(**{**base, **overrides})


class Collector:
    """Batches of ``step`` frames (``observation`` = ``value``); records the seeds its envs are given
    (``reseed_collector`` calls ``set_seed`` then ``reset``)."""

    def __init__(self) -> None:
        self.seeds: list[int] = []
        self.step, self.value = 1000, 0.0

    def __iter__(self):
        while True:
            yield TensorDict(observation=torch.full((self.step, 1), self.value), action=torch.zeros(self.step, 1),
                             batch_size=[self.step])

    def set_seed(self, seed: int) -> None:
        self.seeds.append(seed)

    def reset(self) -> None:
        pass


class Run:
    """A RunControl with a linear layer and a normaliser as the run's state, driven through iterations of ``step`` frames."""

    def __init__(self, cfg: Config, reports: list | None = None) -> None:
        self.collector = Collector()
        self.net = torch.nn.Linear(2, 1)
        self.vecnorm = StableVecNorm(in_keys=["observation"], decay=1.0, reduce_batch_dims=True)
        self.vecnorm._step(TensorDict(), TensorDict(observation=torch.tensor([[0.0], [2.0]]), batch_size=[2]))
        self.evaluated: list[int] = []
        report = None if reports is None else (lambda m, ckpt: reports.append((m["frames"], ckpt and ckpt.name)))
        self.rc = RunControl(cfg, report)
        self.rc.resume({"net": self.net}, self.vecnorm, self.collector)
        self.rc.start({"net": self.net}, self.vecnorm, evaluate=self.evaluate)

    def evaluate(self, frames: int) -> dict[str, float]:
        self.evaluated.append(frames)
        return {"eval/success_rate": frames / 1e4}

    def iterate(self, step: int = 1000) -> list[bool]:
        resets = []
        self.collector.step = step
        try:
            for batch in self.rc.batches(torch.device("cpu")):
                resets.append(self.rc.end_iteration({"ppo/loss_objective": 0.5}, batch.numel()))
            self.result = self.rc.finish()
        finally:
            self.rc.close()
        return resets


def logged(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(autouse=True)
def exported(monkeypatch: pytest.MonkeyPatch) -> list:
    """The policy files a finished run exports (its checkpoint has no actor here: recorded, not written)."""
    calls: list = []
    monkeypatch.setattr("edail_common.run_control.export_policy",
                        lambda ckpt, path: calls.append((ckpt["frames"], Path(path).name)))
    return calls


def test_schedule_of_evaluations_checkpoints_and_reports(tmp_path: Path, exported: list) -> None:
    reports: list = []
    run = Run(config(tmp_path, keep_checkpoints=True, reset_at_checkpoint=True), reports)
    resets = run.iterate()
    d = tmp_path / "rc"
    assert json.loads((d / "config.json").read_text())["checkpoint_interval"] == 1500
    assert run.evaluated == [2000, 4000, 5000]  # every eval_interval, and the final policy at 5000
    assert resets == [False, True, True, False, True]  # boundaries 1500, 3000, 4500 are crossed at 2k, 3k, 5k
    assert run.collector.seeds == [0, ENV_SEED_STRIDE, 2 * ENV_SEED_STRIDE, 3 * ENV_SEED_STRIDE]  # start, each reset
    assert sorted(p.name for p in d.glob("checkpoint_*.pt")) == ["checkpoint_2000.pt", "checkpoint_3000.pt",
                                                                 "checkpoint_5000.pt"]
    assert torch.load(d / "final.pt", weights_only=True)["frames"] == 5000 and exported == [(5000, "policy.pt")]
    # each evaluation is reported with the checkpoint written since the previous report
    assert reports == [(2000, "checkpoint.pt"), (4000, "checkpoint.pt"), (5000, "final.pt")]
    rows = logged(d)
    assert [r["frames"] for r in rows] == [1000, 2000, 3000, 4000, 5000, 5000]
    assert all(r["time/fps"] > 0 and r["time/collect_s"] >= 0 for r in rows[:-1])  # each iteration's speed
    assert [r.get("eval/success_rate") for r in rows] == [None, 0.2, None, 0.4, None, 0.5]
    assert run.result == {"eval/success_rate": 0.5}


def test_without_reset_at_checkpoint_no_reseed_is_asked(tmp_path: Path) -> None:
    run = Run(config(tmp_path, total_frames=3000, seed=4))
    assert run.iterate() == [False, False, False]
    assert run.collector.seeds == [4]  # once, at the start
    assert torch.load(tmp_path / "rc" / "checkpoint.pt", weights_only=True)["frames"] == 3000


def test_stop_at_frames_checkpoints_and_a_resume_continues_the_counters(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture) -> None:
    reports: list = []
    first = Run(config(tmp_path, stop_at_frames=3000), reports)
    first.vecnorm._step(TensorDict(), TensorDict(observation=torch.ones(3, 1), batch_size=[3]))  # count 2 -> 5
    first.iterate()
    assert "stopped at 3000 frames; resume with --resume" in capsys.readouterr().out
    ckpt = torch.load(tmp_path / "rc" / "checkpoint.pt", weights_only=True)
    assert (ckpt["frames"], ckpt["iteration"]) == (3000, 3) and not (tmp_path / "rc" / "final.pt").exists()
    assert reports == [(2000, "checkpoint.pt"), (2000, "checkpoint.pt")]  # the evaluation, again with the newer file
    torch.nn.init.zeros_(first.net.weight)  # the resumed run must load the checkpoint's weights, not these
    second = Run(config(tmp_path, resume=str(tmp_path / "rc" / "checkpoint.pt")))
    assert (second.rc.frames, second.rc.iteration, second.rc.boundary) == (3000, 3, 2)
    assert second.collector.seeds == [2 * ENV_SEED_STRIDE]  # fresh episodes, seeded from the boundary resumed at
    assert torch.equal(torch.get_rng_state(), ckpt["rng"])  # after the envs were seeded
    assert torch.equal(second.net.weight, ckpt["net"]["weight"])
    assert float(second.vecnorm._count["observation"]) == 5.0  # the checkpoint's statistics
    second.iterate()
    assert second.evaluated == [4000, 5000]
    assert [r["frames"] for r in logged(tmp_path / "rc")] == [1000, 2000, 3000, 4000, 5000, 5000]


def test_non_finite_loss_or_batch_saves_nonfinite_pt_and_raises(tmp_path: Path) -> None:
    run = Run(config(tmp_path))
    run.rc.count(1000)
    try:
        with pytest.raises(FloatingPointError, match="non-finite disc/loss at 1000 frames; state saved to .*"
                                                     "nonfinite.pt; the last good one is checkpoint.pt"):
            run.rc.check_losses({"disc/loss": math.nan, "disc/d_expert": math.nan, "ppo/loss_critic": 1.0})
        run.rc.check_losses({"disc/d_expert": math.nan})  # only losses stop a run
        batch = TensorDict(observation=torch.tensor([[0.0, math.inf]]), action=torch.zeros(1, 1), batch_size=[1])
        with pytest.raises(FloatingPointError, match="non-finite observation or action collected at 1000"):
            run.rc.check_finite(batch, ("observation", "action"))
        run.collector.value = math.nan  # the batches a loop iterates are checked before it sees them
        with pytest.raises(FloatingPointError, match="non-finite observation or action collected at 2000"):
            next(run.rc.batches(torch.device("cpu")))
    finally:
        run.rc.close()
    assert torch.load(tmp_path / "rc" / "nonfinite.pt", weights_only=True)["frames"] == 2000  # the latest stop


def test_batches_need_the_collector_given_to_resume(tmp_path: Path) -> None:
    rc = RunControl(config(tmp_path))
    with pytest.raises(RuntimeError, match="RunControl.batches: give the collector to resume\\(\\) first"):
        next(rc.batches(torch.device("cpu")))


def test_a_signal_stops_after_the_iteration_and_close_restores_the_handler(tmp_path: Path) -> None:
    before = signal.getsignal(signal.SIGTERM)
    run = Run(config(tmp_path))
    run.rc.count(1000)
    signal.raise_signal(signal.SIGTERM)  # asks to stop: the iteration is not interrupted
    assert run.rc.stopping() and not run.rc.running()
    run.rc.finish()
    run.rc.close()
    assert signal.getsignal(signal.SIGTERM) is before
    assert torch.load(tmp_path / "rc" / "checkpoint.pt", weights_only=True)["frames"] == 1000
