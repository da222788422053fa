"""Does a run's discriminator score the expert pairs it trained on above expert pairs it never saw?

    python recipes/probe.py memorisation runs/<run>/ckpt_at_1003520.pt runs/<run>/ckpt_at_1503232.pt

A run trains D on a subset of the demonstrations (``--demo-fraction``; 203 of FetchPush's 20,311 pairs at 1 %).
The rest of the file comes from the same expert, so a D that learnt *expert behaviour* scores both alike, and a
D that memorised *its* pairs scores them above the held-out ones. For each checkpoint it prints, in the
run's own normalisation and ``obs_clip``:

* mean D on the training subset and on up to ``--heldout`` held-out pairs (drawn with ``--seed``), and their
  difference, the memorisation gap;
* the fraction of each set at D >= 0.9 (the floor of tau, Eq. 4: where an agent pair would become an
  exploratory positive).

D is ``sigmoid(logit)`` of single (t, eps) draws averaged over ``--draws`` draws and the pairs, as
``disc/d_expert`` averages it during training (one draw per pair and step there).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tensordict import TensorDict

from edail_common.config import Config
from edail_common.methods import METHODS
from edail_common.restore import draw_logits, restore_run

from edail_trl.data import load_demos, subset_demos

TAU_FLOOR = 0.9


def split_demos(cfg: Config, heldout: int, seed: int) -> tuple[TensorDict, TensorDict]:
    """(the run's training subset, up to ``heldout`` of the other pairs drawn uniformly with ``seed``)."""
    demos = load_demos(cfg.demos or cfg.task)
    demos["row"] = torch.arange(demos.shape[0])
    train = subset_demos(demos, cfg.demo_fraction, seed=cfg.seed, rng=cfg.demo_subset_rng)  # the loop's own selection
    rest = torch.ones(demos.shape[0], dtype=torch.bool)
    rest[train["row"]] = False
    others = rest.nonzero().squeeze(-1)
    pick = others[torch.randperm(others.numel(), generator=torch.Generator().manual_seed(seed))[:heldout]]
    return train, demos[pick.sort().values]


@torch.no_grad()
def mean_d(disc: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor, draws: int, seed: int) -> torch.Tensor:
    """Per pair, D = sigmoid(logit) averaged over ``draws`` single-draw evaluations (seeded, so two sets
    probed with the same ``seed`` see the same sequence of draws): the mean of D, as ``disc/d_expert`` is,
    not D of the mean logit (:func:`~edail_common.restore.averaged_d`)."""
    torch.manual_seed(seed)
    return torch.sigmoid(draw_logits(disc, obs, act, draws)).mean(0)


def memorisation(ckpt: str | Path | dict, heldout: int = 4096, draws: int = 8, seed: int = 0) -> dict[str, float]:
    """``d_train``, ``d_heldout``, ``gap`` (= d_train − d_heldout) and the fractions ``train_above_tau`` /
    ``heldout_above_tau`` of pairs with D >= 0.9, for a checkpoint (path or loaded dict) of a
    diffusion-discriminator run."""
    run = restore_run(ckpt)
    cfg = run.cfg
    if METHODS[cfg.method].discriminator != "diffusion":
        raise ValueError(f"method {cfg.method!r} has no diffusion discriminator to probe")
    train, rest = split_demos(cfg, heldout, seed)
    if rest.shape[0] == 0:
        raise ValueError(f"demo_fraction {cfg.demo_fraction} leaves no held-out pair")
    disc = run.discriminator(train["observation"].shape[-1], train["action"].shape[-1])
    d = {name: mean_d(disc, run.normalise(td["observation"]), td["action"], draws, seed)
         for name, td in (("train", train), ("heldout", rest))}
    return {"frames": float(run.frames), "d_train": d["train"].mean().item(),
            "d_heldout": d["heldout"].mean().item(), "gap": (d["train"].mean() - d["heldout"].mean()).item(),
            "train_above_tau": (d["train"] >= TAU_FLOOR).float().mean().item(),
            "heldout_above_tau": (d["heldout"] >= TAU_FLOOR).float().mean().item(),
            "n_train": float(train.shape[0]), "n_heldout": float(rest.shape[0])}


def main(argv: list[str] | None = None) -> list[dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", type=Path)
    p.add_argument("--heldout", type=int, default=4096, help="held-out pairs to score (at most)")
    p.add_argument("--draws", type=int, default=8, help="(t, eps) draws averaged per pair")
    p.add_argument("--seed", type=int, default=0, help="draws the held-out pairs and the (t, eps) draws")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    results = []
    print("| checkpoint | frames | D train | D held-out | gap | train D>=0.9 | held-out D>=0.9 |")
    print("|---|---|---|---|---|---|---|")
    for path in args.checkpoints:
        r = memorisation(path, heldout=args.heldout, draws=args.draws, seed=args.seed)
        results.append(r)
        print(f"| {path} | {r['frames']:.0f} | {r['d_train']:.3f} | {r['d_heldout']:.3f} | {r['gap']:+.3f} | "
              f"{r['train_above_tau']:.3f} | {r['heldout_above_tau']:.3f} |")
    return results

