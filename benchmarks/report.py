"""What the benchmarks share: the --json flag and printing a table with its JSON beside it."""

from __future__ import annotations

import argparse
import json

from lisan_deploy.atomic import write_text_atomic


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                   help="also write the results as JSON to PATH (to stdout without PATH)")


def print_report(table: str, results: dict, json_target: str | None, extra: tuple[str, ...] = ()) -> None:
    """The table on stdout, under the versions it was measured with (`extra`: packages beside the usual
    ones, e.g. xylosim); the results (versions included) as JSON on stdout (`-`) or, atomically, in a file."""
    from lisan_deploy.provenance import environment_versions, versions_line

    results = dict(results, versions=environment_versions(extra))
    print(versions_line(extra))
    print(table)
    if json_target == "-":
        print(json.dumps(results, indent=2))
    elif json_target:
        write_text_atomic(json_target, json.dumps(results, indent=2) + "\n")
