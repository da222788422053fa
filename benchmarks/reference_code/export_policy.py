"""A reference run's policy as this project's policy file, so that ``recipes/evaluate.py`` evaluates it exactly as
it evaluates ours (same env, same episodes, same success rule).

    REF_DIR=~/edail-reference/ref ~/edail-reference/venv/bin/python benchmarks/reference_code/export_policy.py \\
        ~/edail-runs/reference_code/fetchpush_0.01_s0/checkpoint.pt policy.pt
    python recipes/evaluate.py policy.pt --episodes 200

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

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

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


def export(snapshot_path: str, out: str) -> dict:
    from edail_trl.normalization import FrozenObservationNorm
    from edail_trl.policies import make_actor_critic
    from edail_trl.policy_io import save_policy
    from parity_common import WEIGHT_MAP

    state = load_snapshot(snapshot_path)
    from rlf.rl.envs import get_vec_normalize
    runner = state["runner"]
    policy, args = runner["policy"], runner["args"]
    ob_rms = get_vec_normalize(runner["envs"]).ob_rms_dict["observation"]  # the policy's and D's input
    obs_dim = ob_rms.mean.shape[0]
    act_dim = policy.dist.fc_mean.out_features
    hidden = policy.dist.fc_mean.in_features
    actor, _ = make_actor_critic(obs_dim, act_dim, hidden=hidden)
    ours = dict(actor.named_parameters())
    ref = dict(policy.named_parameters())
    with torch.no_grad():
        for name, (which, our_name) in WEIGHT_MAP.items():
            if which == "actor":
                ours[our_name].copy_(ref[name].reshape(ours[our_name].shape))
    loc = torch.as_tensor(ob_rms.mean, dtype=torch.float64)
    scale = torch.sqrt(torch.as_tensor(ob_rms.var, dtype=torch.float64) + EPS)
    meta = dict(task="fetchpush", method="reference_code", seed=int(args.seed), frames=int(state["frames"]),
                demo_fraction=float(args.traj_frac), init_noise=0.0, arm_joint_limits="limited",
                run_name=f"reference_code_fetchpush_{args.traj_frac:g}_s{args.seed}")
    save_policy(out, actor, FrozenObservationNorm(loc, scale, clip=CLIP), hidden=hidden, **meta)
    return meta


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("snapshot", help="a run's checkpoint.pt (resume.py)")
    parser.add_argument("out", help="the policy file to write")
    args = parser.parse_args(argv)
    if not os.environ.get("REF_DIR"):
        parser.error("set REF_DIR to the reference checkout (the workspace's ref/)")
    meta = export(args.snapshot, args.out)
    print(f"wrote {args.out}: {meta['run_name']} at {meta['frames']} frames")


if __name__ == "__main__":
    main()
