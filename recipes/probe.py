"""Run one of the checkpoint probes (``recipes/probes/``): ``python recipes/probe.py <probe> [its arguments]``.

    python recipes/probe.py --help                                  # the list of probes
    python recipes/probe.py push_failures runs/<run>/checkpoint.pt --episodes 200
    python recipes/probe.py support runs/<run>/checkpoint.pt --help # one probe's own options
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

from edail_trl.errors import run_command

PROBES = sorted(p.stem for p in (Path(__file__).resolve().parent / "probes").glob("*.py") if p.stem != "__init__")


def _summary(name: str) -> str:
    doc = importlib.import_module(f"probes.{name}").__doc__ or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def main(argv: list[str] | None = None) -> object:
    argv = sys.argv[1:] if argv is None else list(argv)
    usage = "usage: probe.py <probe> [its arguments]   (probe.py <probe> --help: the probe's own options)"
    if not argv or argv[0] in ("-h", "--help"):
        print(usage + "\n\nprobes:")
        for name in PROBES:
            print(f"  {name:<20} {_summary(name)}")
        raise SystemExit(0 if argv else 2)
    name, rest = argv[0], argv[1:]
    if name not in PROBES:
        print(f"{usage}\nprobe.py: error: unknown probe {name!r}; probes: {', '.join(PROBES)}", file=sys.stderr)
        raise SystemExit(2)
    module = importlib.import_module(f"probes.{name}")
    sys.argv[0] = f"probe.py {name}"  # argparse's usage line names the probe
    return module.main(rest)


if __name__ == "__main__":
    run_command(main)
