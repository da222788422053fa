"""Export a training checkpoint's policy as a standalone policy file (the actor and its frozen observation
statistics, a few hundred kB), loadable without the training code by ``edail_trl.load_policy``:

    python recipes/export_policy.py runs/<run>/final.pt docs/results/policies/<run>.pt

Every run also writes its final policy as ``<run>/policy.pt``. ``recipes/evaluate.py`` accepts either file.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from edail_common.restore import export_policy
from edail_common.run_io import load_checkpoint

from edail_trl.errors import run_command


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="an adversarial run's checkpoint.pt / final.pt")
    p.add_argument("out", type=Path, help="the policy file to write")
    args = p.parse_args(argv)
    out = export_policy(load_checkpoint(args.checkpoint), args.out)
    print(f"{out} ({out.stat().st_size / 1024:.0f} kB)")
    return out


if __name__ == "__main__":
    run_command(main)
