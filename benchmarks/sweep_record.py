"""A sweep's record without its weights: sweep.json and each trial's run.json, status.json and curve.csv.

That is everything `lisan-report` reads, a few kilobytes a trial against the tens of megabytes of a
trial's checkpoints and resume point, so a sweep's figures can live in git and be reported again:

    python benchmarks/sweep_record.py runs/table2-hopper benchmarks/results/table2-hopper
    lisan-report benchmarks/results/table2-hopper --out docs/table2-hopper

A DEST that holds anything but an earlier record is refused.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.atomic import write_bytes_atomic
from lisan_deploy.cli import run_main
from lisan_deploy.errors import LisanError

TRIAL_FILES = ("run.json", "status.json", "curve.csv")
MARKER = ".lisan-sweep-record"


def copy_record(sweep: Path, dest: Path) -> int:
    """Copy the record of `sweep` into `dest`; the number of files written."""
    try:
        trials = json.loads((sweep / "sweep.json").read_text())["trials"]
    except (OSError, ValueError, KeyError, TypeError):
        raise LisanError(f"{sweep} holds no readable lisan-sweep (sweep.json)") from None
    if dest.exists() and any(dest.iterdir()) and not (dest / MARKER).exists():
        raise LisanError(f"{dest} is not empty and holds no sweep record: choose another folder")
    written = 0
    for rel in ["sweep.json", *(f"{t['name']}/{f}" for t in trials for f in TRIAL_FILES)]:
        src = sweep / rel
        if src.exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(dest / rel, src.read_bytes())
            written += 1
    (dest / MARKER).write_text("a lisan-sweep record (benchmarks/sweep_record.py)\n")
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep", type=Path, help="a lisan-sweep folder")
    p.add_argument("dest", type=Path, help="the folder for its record (created; an earlier record is updated)")
    args = p.parse_args(argv)
    n = copy_record(args.sweep, args.dest)
    print(f"sweep_record: {n} files from {args.sweep} in {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main("sweep_record", main))
