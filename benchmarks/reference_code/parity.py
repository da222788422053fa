"""The parity table: each piece of the training loop, run by the authors' code and by ours on the same weights, inputs
and random draws, and the largest difference between their outputs.

    REF_DIR=~/edail-reference/ref ~/edail-reference/venv/bin/python benchmarks/reference_code/parity.py

Run in the reference workspace's venv (``setup.sh``), which imports both codes. It builds one reference runner for
the Push configuration (``parity_common.reference_runner``, 2 envs) and prints a markdown table
``piece | max |difference| | same? | note``; the pieces live in ``parity_obs.py`` (observation normaliser),
``parity_disc.py`` (discriminator, tau, exploratory buffer, reward, return normalisation, D steps) and
``parity_ppo.py`` (GAE, PPO losses and step, initial policy, LR schedule, PPO steps). A piece that differs by design
names its row of docs/concepts.md "Deviations"; ``--json FILE`` also writes the rows.
``tests/test_reference_harness.py`` runs this script when ``EDAIL_REFERENCE_WORK`` is set and checks each piece's
verdict against the expected one (:data:`EXPECTED_DIFFERENT`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

import torch

from parity_common import Row, reference_runner

# pieces where the two codes differ by design (docs/concepts.md, "Deviations"); every other piece must be the same
EXPECTED_DIFFERENT = {
    *(f"observation normaliser (default): {piece}" for piece in (
        "normalised obs, features of std ~1", "normalised obs, a feature of std ~1e-5", "count after the stream",
        "running mean after the stream, relative")),
    # with the reference's counting and scale: the order of update and normalisation at a partial reset, and the
    # reference's prior in a feature of tiny variance (rows 14 and 22)
    "observation normaliser (reference counting and scale): normalised obs, features of std ~1",
    "observation normaliser (reference counting and scale): normalised obs, a feature of std ~1e-5",
    "reward / sqrt(Var[discounted return] + 1e-8), first episode (60 steps)",  # row 16
    "the same, steps 240-300",
    "4 PPO lr at every update",  # row 25: ceil against floor of total frames / frames per update
    "5 PPO updates per 5e6-frame run",
}


def all_rows(work: str) -> list[Row]:
    import refpatches  # noqa: F401  the reference's import paths and the launcher's patches, before any piece
    import parity_disc
    import parity_obs
    import parity_ppo

    torch.set_num_threads(1)
    out: list[Row] = []
    for label, options in (("default", {}), ("reference counting and scale",
                                             {"counting": "per_env_step", "scale_rule": "add_eps"})):
        for row in parity_obs.rows(None, **options):
            out.append(dataclasses.replace(row, piece=row.piece.replace(
                "observation normaliser", f"observation normaliser ({label})")))
    runner = reference_runner(work)
    out += parity_ppo.rows(runner)
    out += parity_disc.rows(runner)
    return out


def markdown(rows: list[Row]) -> str:
    lines = ["| piece | max abs difference | same? | note |", "|---|---|---|---|"]
    for r in rows:
        diff = "0" if r.max_abs_diff == 0 else (f"{r.max_abs_diff:.3g}" if math.isfinite(r.max_abs_diff) else "∞")
        lines.append(f"| {r.piece} | {diff} | {'yes' if r.same else '**no**'} | {r.note} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", default=os.environ.get("REFWORK", os.path.expanduser("~/edail-reference")),
                        help="the workspace of setup.sh (demos, the runner's scratch directory)")
    parser.add_argument("--json", type=Path, help="also write the rows to this file")
    args = parser.parse_args(argv)
    if not os.environ.get("REF_DIR"):
        parser.error("set REF_DIR to the reference checkout (the workspace's ref/)")
    rows = all_rows(args.work)
    print(markdown(rows))
    if args.json:
        args.json.write_text(json.dumps([dataclasses.asdict(r) | {"same": r.same} for r in rows], indent=1))
    unexpected = [r.piece for r in rows if r.same == (r.piece in EXPECTED_DIFFERENT)]
    if unexpected:
        print(f"\nunexpected verdicts: {unexpected}")
    return 1 if unexpected else 0


if __name__ == "__main__":
    sys.exit(main())
