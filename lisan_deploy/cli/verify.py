"""`lisan-verify`: replay a lisan-run log through the float actor and report how far the deployment drifts.

The float reference is the actor checkpoint (torch) or an ONNX model whose outputs are `action` and
`spikes_<l>` per layer (the float ONNX of `lisan-export`, or any model of the same interface).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from lisan_deploy.atomic import check_writable
from lisan_deploy.errors import LisanError

from . import command_parser, fraction_or_percent, real, run_main


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "lisan-verify",
        "Replay the observations of a lisan-run MCAP log through the float actor and report spike "
        "agreement per layer and per timestep, firing rates, action error and (with --closed-loop) the "
        "float actor's return on the same seeds. Exits 1 when a threshold is violated.",
        "lisan-verify run.mcap --against model.pt --closed-loop --min-spike-agreement 0.95 "
        "--max-action-error 0.05",
        "lisan-verify run.mcap --against model.int8.onnx --plot verify.png   # exact: 100.00 %")
    p.add_argument("log", help="MCAP log written by lisan-run")
    p.add_argument("--against", required=True, help="float model: actor checkpoint (.pt) or ONNX model (.onnx)")
    p.add_argument("--min-spike-agreement", type=fraction_or_percent, default=None,
                   help="fail (exit 1) if any layer's spike agreement is below this: a fraction (0.95) or a percent "
                        "(95 or 95%%, as the report shows it; a value above 1 is a percent)")
    p.add_argument("--max-action-error", type=real(0.0), default=None,
                   help="fail (exit 1) if the mean absolute action error exceeds this")
    p.add_argument("--any-checkpoint", action="store_true",
                   help="compare against a checkpoint other than the one the netlist was exported from "
                        "(same sizes), instead of refusing it")
    p.add_argument("--closed-loop", action="store_true",
                   help="also run the float actor on the log's seeds and compare returns")
    p.add_argument("--plot", default=None, help="write a PNG: actions over time, one step's rasters, agreement")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quiet", action="store_true",
                   help="no report and no progress bars: only FAIL lines, the plot's path and errors (the exit code "
                        "is unchanged); progress bars are drawn on stderr only where it is a terminal")
    return p


def progress_bars(quiet: bool):
    """tqdm with this command's settings: on stderr, drawn only where it is a terminal, never with --quiet or
    --json."""
    from functools import partial

    from tqdm import tqdm

    return partial(tqdm, file=sys.stderr, disable=True if quiet else None, mininterval=0.5, leave=False)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.plot:
        check_writable(args.plot)
    from lisan_deploy.exporters.verify import (NotTheExportedCheckpoint, format_verification, plot_report,
                                               threshold_failures, verify_run)
    from lisan_deploy.runtime.mcap_read import read_run_log

    bars = progress_bars(args.quiet or args.json)
    log_path = Path(args.log)
    with bars(total=log_path.stat().st_size if log_path.is_file() else 0, unit="B", unit_scale=True,
              desc="reading the log") as bar:
        log = read_run_log(args.log, progress=lambda offset: bar.update(offset - bar.n))
    log.require_lisan()
    if not log.complete:  # the report stands on what was recovered; the exit code is that of the checks
        print(f"lisan-verify: warning: {log.truncated_note()}", file=sys.stderr)
    try:
        out, replay, reference = verify_run(log, args.against, args.any_checkpoint, args.closed_loop, bars)
    except NotTheExportedCheckpoint as exc:
        raise LisanError(f"{exc}; --any-checkpoint compares anyway") from None
    out["log"] = args.log
    out["failures"] = failures = threshold_failures(out, args.min_spike_agreement, args.max_action_error)
    if args.json:
        print(json.dumps(out, indent=2))
    elif not args.quiet:
        print(format_verification(out))
    if not args.json:
        for f in failures:
            print(f"FAIL: {f}")
    if args.plot:
        plot_report(replay, log, args.plot, reference, args.min_spike_agreement, out.get("closed_loop_statistics"))
        if not args.json:
            print(f"plot: {args.plot}")
    return 1 if failures else 0


def entry() -> int:
    return run_main("lisan-verify", main)


if __name__ == "__main__":
    sys.exit(entry())
