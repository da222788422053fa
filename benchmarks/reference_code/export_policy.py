"""A reference run's policy as this project's policy file, so that ``recipes/evaluate.py`` evaluates it exactly as
it evaluates ours (same env, same episodes, same success rule).

    REF_DIR=~/edail-reference/ref ~/edail-reference/venv/bin/python benchmarks/reference_code/export_policy.py \\
        ~/edail-runs/reference_code/fetchpush_0.01_s0/checkpoint.pt policy.pt
    python recipes/evaluate.py policy.pt --episodes 200

A run that ended is exported from the model file the reference saves at its end, ``<run>/data/trained_models/
<env>/<name>/model_<updates>.pt`` (with ``--seed``): the last snapshot is up to 61 updates older.

The snapshot's actor (``DistActorCritic``: 256x2 tanh trunk, Gaussian mean head, state-independent log-std)
maps one to one onto :func:`edail_trl.policies.make_actor_critic`'s (``parity_common.WEIGHT_MAP``; the parity
table checks that both give the same log-probabilities). The observation statistics become a frozen normaliser
with the reference's scale ``sqrt(var + 1e-8)`` and clip 10 (``rlf/rl/envs.py`` L352-372).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

import torch

CLIP, EPS = 10.0, 1e-8  # the reference's VecNormalize clipob and epsilon


def load_snapshot(path: str):
    """A snapshot of ``resume.py``, unpickled: the reference's modules on the path, and ``edail/main.py``'s
    ``EDAILSettings`` where the snapshot names it (``__main__``, as the launcher ran it)."""
    import refpatches  # noqa: F401  import paths and patched classes
    import resume

    spec = importlib.util.spec_from_file_location("edail_reference_main",
                                                  os.path.join(os.environ["REF_DIR"], "edail", "main.py"))
    main = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = main
    spec.loader.exec_module(main)
    sys.modules["__main__"].EDAILSettings = main.EDAILSettings
    return resume.load(path)


def from_snapshot(path: str) -> tuple[dict, object, dict]:
    """(the actor's parameters by the reference's names, the observation statistics, the run's facts) of a
    ``resume.py`` snapshot."""
    state = load_snapshot(path)
    from rlf.rl.envs import get_vec_normalize  # on the path once the snapshot's modules are

    runner = state["runner"]
    policy, args = runner["policy"], runner["args"]
    ob_rms = get_vec_normalize(runner["envs"]).ob_rms_dict["observation"]  # the policy's and D's input
    params = {name: p.detach() for name, p in policy.named_parameters()}
    return params, ob_rms, dict(seed=int(args.seed), traj_frac=float(args.traj_frac), frames=int(state["frames"]))


def from_model_file(path: str, seed: int, traj_frac: float, frames_per_update: int) -> tuple[dict, object, dict]:
    """The same of a model file the reference saves itself (``data/trained_models/.../model_<updates>.pt``:
    the policy's state dict, the observation statistics and the number of updates done), which holds no seed."""
    import refpatches  # noqa: F401  the reference's modules on the path, to unpickle its RunningMeanStd

    model = torch.load(path, map_location="cpu", weights_only=False)  # the user's own run's file
    return model["policy"], model["ob_rms"]["observation"], dict(seed=seed, traj_frac=traj_frac,
                                                                  frames=int(model["step"]) * frames_per_update)


def export(params: dict, ob_rms, run: dict, out: str) -> dict:
    from edail_trl.normalization import FrozenObservationNorm
    from edail_trl.policies import make_actor_critic
    from edail_trl.policy_io import save_policy
    from parity_common import WEIGHT_MAP

    obs_dim = ob_rms.mean.shape[0]
    act_dim, hidden = params["dist.fc_mean.weight"].shape
    actor, _ = make_actor_critic(obs_dim, act_dim, hidden=hidden)
    ours = dict(actor.named_parameters())
    with torch.no_grad():
        for name, (which, our_name) in WEIGHT_MAP.items():
            if which == "actor":
                ours[our_name].copy_(params[name].reshape(ours[our_name].shape))
    loc = torch.as_tensor(ob_rms.mean, dtype=torch.float64)
    scale = torch.sqrt(torch.as_tensor(ob_rms.var, dtype=torch.float64) + EPS)
    meta = dict(task="fetchpush", method="reference_code", seed=run["seed"], frames=run["frames"],
                demo_fraction=run["traj_frac"], init_noise=0.0, arm_joint_limits="limited",
                run_name=f"reference_code_fetchpush_{run['traj_frac']:g}_s{run['seed']}")
    save_policy(out, actor, FrozenObservationNorm(loc, scale, clip=CLIP), hidden=hidden, **meta)
    return meta


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("snapshot", help="a run's checkpoint.pt (resume.py), or a model_<updates>.pt the "
                        "reference saved (then --seed is needed)")
    parser.add_argument("out", help="the policy file to write")
    parser.add_argument("--seed", type=int, default=None, help="the run's seed (a model file does not hold it)")
    parser.add_argument("--traj-frac", type=float, default=0.01, help="the run's demonstration fraction (model file)")
    parser.add_argument("--frames-per-update", type=int, default=32 * 128,
                        help="frames per update, --num-processes x --num-steps (model file)")
    args = parser.parse_args(argv)
    if not os.environ.get("REF_DIR"):
        parser.error("set REF_DIR to the reference checkout (the workspace's ref/)")
    if Path(args.snapshot).name.startswith("model_"):
        if args.seed is None:
            parser.error("a reference model file holds no seed: give --seed")
        loaded = from_model_file(args.snapshot, args.seed, args.traj_frac, args.frames_per_update)
    else:
        loaded = from_snapshot(args.snapshot)
    meta = export(*loaded, args.out)
    print(f"wrote {args.out}: {meta['run_name']} at {meta['frames']} frames")


if __name__ == "__main__":
    main()
