"""Learning curves of several runs on one plot (the shipped actors' comparison in examples/).

    python benchmarks/plot_curves.py OUT.png LABEL=RUN_DIR/curve.csv [LABEL=... ...] [--until STEPS] [--force]

Each curve is the evaluation return (mean of 10 deterministic episodes, shaded +- one std) that
lisan-train writes to curve.csv; --until cuts every curve at a common step budget.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.atomic import refuse_existing
from lisan_deploy.errors import LisanError
from lisan_deploy.plotting import pyplot, save_figure


def read_curve(path: Path, until: int | None) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if until is None or int(r["step"]) <= until]
    if not rows:
        raise SystemExit(f"plot_curves: {path} has no evaluations{'' if until is None else f' up to {until}'}")
    return {k: np.array([float(r[k]) for r in rows]) for k in ("step", "eval_return", "eval_return_std")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="PNG to write")
    p.add_argument("curves", nargs="+", metavar="LABEL=CSV", help="a label and a curve.csv")
    p.add_argument("--until", type=int, default=None, help="cut every curve at this step")
    p.add_argument("--title", default="Hopper-v5, seed 0", help="plot title")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    args = p.parse_args(argv)
    if not args.force:
        try:
            refuse_existing(args.out)
        except LisanError as exc:
            raise SystemExit(f"plot_curves: {exc}") from None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for item in args.curves:
        label, sep, path = item.partition("=")
        if not sep:
            p.error(f"{item!r}: expected LABEL=path/to/curve.csv")
        c = read_curve(Path(path), args.until)
        ax.plot(c["step"], c["eval_return"], marker="o", ms=2.5, label=label)
        ax.fill_between(c["step"], c["eval_return"] - c["eval_return_std"], c["eval_return"] + c["eval_return_std"],
                        alpha=0.15)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (mean ± std)")
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
