"""`lisan-report`: Table 2 (Markdown and CSV) and the paper's figures from a lisan-sweep directory."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from lisan_deploy.atomic import make_folder, write_text_atomic
from . import command_parser, run_main
from lisan_deploy.errors import LisanError

MARKER = ".lisan-report"  # a folder holding it is a report's: its files are rewritten without --force
OUTPUTS = ("table2.md", "table2.csv", "curves.png", "codings.png", "neurons.png")


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "lisan-report",
        "Report a lisan-sweep: Table 2 as the LISAN paper defines it (per model and environment, the "
        "maximum over evaluations of the return averaged over seeds; and each seed's best, mean +- std) "
        "as Markdown and CSV, the spiking actors' output population (silent and saturated neurons, "
        "evaluations at which it was dead) in the Markdown, learning curves with a std band per "
        "environment (Fig. 4), the input codings where the grid has a coding axis (Fig. 5), and Fig. 2 "
        "(LIF against LISN dynamics). "
        "Reports a sweep still running over the steps all its seeds have reached.",
        "lisan-report runs/table2                  # into runs/table2/report/",
        "lisan-report runs/table2 --out docs/table2",
        "lisan-report runs/table2 --finished      # a running sweep: finished trials only",
        "lisan-report runs/lisan-hopper-10        # a lisan-train --seeds group: one model, its seeds",
        "lisan-report --neurons fig2.png           # Fig. 2 alone: no sweep needed")
    p.add_argument("sweep_dir", nargs="?", help="a lisan-sweep directory, or a lisan-train --seeds group folder "
                                                 "(group.json and s<seed>/ run folders: one model's seeds)")
    p.add_argument("--out", default=None, help="folder for the report (default SWEEP_DIR/report)")
    p.add_argument("--neurons", metavar="PNG", default=None, help="write Fig. 2 to PNG (with or without a sweep)")
    p.add_argument("--force", action="store_true", help="replace report files in an --out folder made by hand")
    p.add_argument("--finished", action="store_true",
                   help="report finished trials only (a running sweep's table then has no seed cut short)")
    p.add_argument("--quiet", action="store_true", help="print nothing (the files are still written)")
    return p


def check_out(out: Path, force: bool) -> None:
    """Rewrite a report folder's own files; in any other folder, refuse to replace a file without --force."""
    if (out / MARKER).exists() or force:
        return
    clash = [name for name in OUTPUTS if (out / name).exists()]
    if clash:
        raise LisanError(f"{out / clash[0]} exists and {out} is not a lisan-report folder: --force replaces it")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from lisan_deploy.report.figures import codings_figure, curves_figure, neuron_figure

    if args.sweep_dir is None and args.neurons is None:
        raise LisanError("give a sweep directory, or --neurons PNG for Fig. 2 alone")
    if args.neurons is not None:
        if Path(args.neurons).exists() and not args.force:
            raise LisanError(f"{args.neurons} exists: --force replaces it")
        neuron_figure(args.neurons)
    if args.sweep_dir is None:
        return 0
    from lisan_deploy.report.results import (NoSweep, population, population_markdown, read_sweep, table2, table2_csv,
                                             table2_markdown)

    try:
        groups, missing = read_sweep(args.sweep_dir, finished_only=args.finished)
    except NoSweep as exc:
        raise LisanError(f"{exc} (lisan-train --seeds)") from None
    if not groups:
        what = "is finished" if args.finished else "has an evaluation"
        raise LisanError(f"{args.sweep_dir}: no trial {what} yet ({len(missing)} trials)")
    out = Path(args.out) if args.out else Path(args.sweep_dir) / "report"
    check_out(out, args.force)
    make_folder(out)
    write_text_atomic(out / MARKER, "lisan-report writes this folder's files\n")
    rows = table2(groups)
    markdown = table2_markdown(rows)
    outputs = population_markdown(population(groups))
    if outputs:
        markdown += "\n" + outputs
    write_text_atomic(out / "table2.md", markdown)
    write_text_atomic(out / "table2.csv", table2_csv(rows))
    curves_figure(groups, out / "curves.png", "Learning curves")
    written = ["table2.md", "table2.csv", "curves.png"]
    if codings_figure(groups, out / "codings.png"):
        written.append("codings.png")
    if args.neurons is None:
        neuron_figure(out / "neurons.png")
        written.append("neurons.png")
    if not args.quiet:
        print(markdown)
        if missing:
            print(f"{'not finished' if args.finished else 'not yet evaluated'} ({len(missing)}): {', '.join(missing)}")
        print(f"wrote {', '.join(written)} in {out}")
    return 0


def entry() -> int:
    return run_main("lisan-report", main)


if __name__ == "__main__":
    sys.exit(entry())
