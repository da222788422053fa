"""What is in a FetchPush run's exploratory buffer, and how a discriminator scores it.

    python recipes/probe_exploratory.py runs/grid/edail_fetchpush_0.01_s1/final.pt \
        --score-with runs/grid/drail_fetchpush_0.01_s1/final.pt

For the checkpoint of an EDAIL FetchPush run it prints:

* the agent's mean block height, from the observation normaliser's running mean (entry 5 of the 16-d
  observation; the block rests on the table at z = 0.425, so a lower mean means blocks knocked off the table);
* how many of the buffer's pairs have the block below the table (z < 0.4);
* D (each logit averaged over ``--draws`` (t, eps) draws) on the run's expert subset, on the buffer's
  off-table and on-table pairs and on the off-table and on-table pairs of the checkpoint's own policy
  (``--agent-envs`` envs × 60 steps, frozen normaliser), with the mean largest |normalised feature| of each set;

and the same D columns for every ``--score-with`` checkpoint (e.g. a DRAIL run, whose D never trained on
exploratory positives), each with its own normaliser statistics. The buffer stores observations normalised with
the statistics in force when they were selected; they are mapped back with the checkpoint's final statistics,
which is exact for the recipes' count-based normaliser and an approximation for an EMA (docs/concepts.md §6).
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parent))

from edail_common.config import Config  # noqa: E402
from edail_common.methods import METHODS, build_discriminator  # noqa: E402
from edail_common.run_io import load_checkpoint  # noqa: E402

from edail_trl import denormalize_observation, normalize_observation  # noqa: E402
from edail_trl.data import load_demos, subset_demos  # noqa: E402
from edail_trl.envs.fetch_push import BLOCK_Z_INDEX, TABLE_TOP_Z  # noqa: E402
from edail_trl.normalization import StableVecNorm  # noqa: E402

BLOCK_Z, TABLE_Z = BLOCK_Z_INDEX, TABLE_TOP_Z  # the block's height entry; below the table top it fell off


def _vecnorm(ckpt: dict) -> StableVecNorm:
    """The run's ``StableVecNorm`` with its checkpointed state."""
    cfg = Config.from_saved(ckpt["config"])
    vecnorm = StableVecNorm(in_keys=["observation"], decay=cfg.obs_norm_decay, reduce_batch_dims=True)
    with warnings.catch_warnings():  # "not initialized and not shared": only matters for collector workers
        warnings.simplefilter("ignore", UserWarning)
        vecnorm.load_state_dict(ckpt["vecnorm"])
    return vecnorm


def normaliser(ckpt: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(loc, scale) of the observation, as the run's ``StableVecNorm`` computes them from its checkpointed state
    (in float64), in the observations' float32."""
    vecnorm = _vecnorm(ckpt)
    return vecnorm.loc["observation"].float(), vecnorm.scale["observation"].float()


def normalise(obs: torch.Tensor, ckpt: dict) -> torch.Tensor:
    """Raw observations as the run's policy and D saw them: the checkpoint's statistics, then its ``obs_clip``
    (``normalize_observation``, as the loop normalises its expert batches)."""
    clip = Config.from_saved(ckpt["config"]).obs_clip
    td = TensorDict(observation=obs, batch_size=obs.shape[:-1])
    return normalize_observation(td, _vecnorm(ckpt), clip=clip or None)["observation"]


def denormalise(z: torch.Tensor, ckpt: dict) -> torch.Tensor:
    """Normalised observations back to raw ones with the checkpoint's statistics (``denormalize_observation``;
    an entry clipped at ``obs_clip`` comes back at the clip's edge, not at its raw value)."""
    return denormalize_observation(TensorDict(observation=z, batch_size=z.shape[:-1]), _vecnorm(ckpt))["observation"]


def buffer_pairs(ckpt: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(observation, action) of the checkpoint's exploratory buffer, as stored (observations normalised with the
    statistics in force when each pair was selected); empty ``[0, ...]`` tensors when nothing was selected."""
    storage = ckpt["split"]["_extra_state"]["buffer"]["_storage"]
    if not storage["initialized"]:
        return torch.empty(0), torch.empty(0)
    n = storage["_len"]
    return storage["_storage"]["observation"][:n], storage["_storage"]["action"][:n]


@torch.no_grad()
def mean_d(disc, obs: torch.Tensor, act: torch.Tensor, draws: int) -> float:
    """Mean over pairs of sigmoid(logit averaged over ``draws`` calls)."""
    if obs.shape[0] == 0:
        return float("nan")
    td = TensorDict(observation=obs, action=act, batch_size=[obs.shape[0]])
    logits = torch.stack([disc(td.clone())["disc_logit"] for _ in range(draws)])
    return torch.sigmoid(logits.mean(0)).mean().item()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="an EDAIL FetchPush checkpoint.pt / final.pt")
    p.add_argument("--score-with", type=Path, nargs="*", default=[], help="other runs' checkpoints whose D to use")
    p.add_argument("--draws", type=int, default=8, help="(t, eps) draws averaged per logit")
    p.add_argument("--agent-envs", type=int, default=32,
                   help="envs x 60 steps of the checkpoint's policy whose pairs D also scores (0: none)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.manual_seed(args.seed)

    ckpt = load_checkpoint(args.checkpoint)
    cfg = Config.from_saved(ckpt["config"])
    if cfg.task != "fetchpush":
        raise SystemExit(f"probe_exploratory: FetchPush runs only (entry {BLOCK_Z} is the block height), "
                         f"got task {cfg.task!r}")
    loc, _ = normaliser(ckpt)
    obs, act = buffer_pairs(ckpt)
    n = obs.shape[0]
    expert = subset_demos(load_demos(cfg.demos or cfg.task), cfg.demo_fraction, seed=cfg.seed)
    if n:
        obs = denormalise(obs, ckpt)
    else:  # nothing selected yet (e.g. a smoke run)
        obs, act = expert["observation"][:0], expert["action"][:0]
    off = obs[:, BLOCK_Z] < TABLE_Z
    print(f"{args.checkpoint}: {ckpt['frames']} frames; agent block height (normaliser mean) "
          f"{loc[BLOCK_Z]:.3f}; buffer {n} pairs, {int(off.sum())} ({off.float().mean():.0%}) with the block "
          f"below the table")
    sets = {"expert subset": (expert["observation"], expert["action"]),
            "buffer off-table": (obs[off], act[off]), "buffer on-table": (obs[~off], act[~off])}
    if args.agent_envs:
        from probe_reward_noise import agent_pairs  # here: probe_reward_noise imports this module

        agent_obs, agent_act = agent_pairs(ckpt, args.agent_envs, 60, args.seed + 321)
        agent_obs = denormalise(agent_obs, ckpt)
        agent_off = agent_obs[:, BLOCK_Z] < TABLE_Z
        print(f"  agent pairs {len(agent_obs)}, {int(agent_off.sum())} ({agent_off.float().mean():.0%}) with the "
              f"block below the table")
        sets |= {"agent off-table": (agent_obs[agent_off], agent_act[agent_off]),
                 "agent on-table": (agent_obs[~agent_off], agent_act[~agent_off])}
    for path in [args.checkpoint, *args.score_with]:
        other = ckpt if path == args.checkpoint else load_checkpoint(path)
        other_cfg = Config.from_saved(other["config"])
        disc = build_discriminator(METHODS[other_cfg.method], other_cfg, obs.shape[-1], act.shape[-1])
        disc.load_state_dict(other["disc"])
        mu, sd = normaliser(other)
        cells = []
        for name, (o, a) in sets.items():
            absmax = ((o - mu) / sd).abs().amax(-1).mean().item() if len(o) else float("nan")  # before the clip
            cells.append(f"{name}: D {mean_d(disc, normalise(o, other), a, args.draws):.3f}, max|z| {absmax:.1f}")
        print(f"  D of {path} ({other_cfg.method}): " + "; ".join(cells))


if __name__ == "__main__":
    main()
