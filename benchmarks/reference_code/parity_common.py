"""Shared by the parity pieces: a real reference runner built by the reference's own code, and the table's row.

:func:`reference_runner` builds what ``edail/main.py`` builds for the Push configuration (``push_edail_args.sh``)
— envs, policy, PPO, the EDAIL discriminator with its exploratory buffer, rollout storage, demo subset — through
``EDAILSettings().create_runner()``, under the launcher's patches, with ``num_processes`` envs. The parity pieces
take their reference objects and functions from it, so each comparison runs the authors' code, not a rewrite.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import os
import shlex
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


# The reference policy's parameter name -> (ours: "actor" or "critic", parameter name). The reference's DiagGaussian keeps
# its log-std as a [1, act_dim] parameter, ours as [act_dim]; both broadcast to the action shape.
WEIGHT_MAP: dict[str, tuple[str, str]] = {
    "actor.net.0.weight": ("actor", "module.0.module.body.0.weight"),
    "actor.net.0.bias": ("actor", "module.0.module.body.0.bias"),
    "actor.net.2.weight": ("actor", "module.0.module.body.2.weight"),
    "actor.net.2.bias": ("actor", "module.0.module.body.2.bias"),
    "dist.fc_mean.weight": ("actor", "module.0.module.mean.weight"),
    "dist.fc_mean.bias": ("actor", "module.0.module.mean.bias"),
    "dist.logstd": ("actor", "module.0.module.log_std"),
    "critic.net.0.weight": ("critic", "module.body.0.weight"),
    "critic.net.0.bias": ("critic", "module.body.0.bias"),
    "critic.net.2.weight": ("critic", "module.body.2.weight"),
    "critic.net.2.bias": ("critic", "module.body.2.bias"),
    "critic_head.weight": ("critic", "module.head.weight"),
    "critic_head.bias": ("critic", "module.head.bias"),
}


@dataclasses.dataclass
class Row:
    """One line of the parity table: a piece of the loop, the largest absolute difference between the two codes'
    outputs on the same weights, inputs and draws, whether that is within ``tol``, and what was compared."""

    piece: str
    max_abs_diff: float
    tol: float
    note: str = ""

    @property
    def same(self) -> bool:
        return self.max_abs_diff <= self.tol


def push_args(work: str, extra: str = "") -> str:
    """The Push configuration's flags (``push_edail_args.sh``) with the workspace's demo file, plus ``extra``."""
    text = (HERE / "push_edail_args.sh").read_text()
    body = text.split('PUSH_ARGS="', 1)[1].split('"', 1)[0].replace("\\\n", " ")
    body = body.replace("${TRAJ}", os.path.join(work, "expert_datasets", "push_project.pt"))
    return " ".join(shlex.split(body) + shlex.split(extra))


def reference_runner(work: str, seed: int = 0, num_processes: int = 2, extra: str = "") -> Any:
    """A reference ``Runner`` for the Push configuration (after its ``setup()``), built in ``work/parity_run``."""
    ref = os.environ["REF_DIR"]
    import refpatches  # noqa: F401  the launcher's patches (env registration, CPU device, logging)

    run_dir = Path(work) / "parity_run"
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / "config.yaml").exists():
        (run_dir / "config.yaml").write_text((Path(ref) / "config.yaml").read_text())
    os.chdir(run_dir)
    spec = importlib.util.spec_from_file_location("edail_reference_main", os.path.join(ref, "edail", "main.py"))
    main = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = main
    spec.loader.exec_module(main)
    args = push_args(work, f"--seed {seed} --num-processes {num_processes} {extra}")
    runner = main.EDAILSettings(args_str=args).create_runner()
    runner.setup()
    return runner
