"""`lisan-netlist`: the supported edit path for a netlist. `check` lists every problem (schema, semantics,
content hash), one line each; `rehash` accepts an intended edit by recomputing the content hash."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from lisan_deploy.cli import HelpFormatter, command_parser, examples, run_main
from lisan_deploy.errors import LisanError


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "lisan-netlist",
        "Check a lisan-netlist (schema, semantics, content hash) or accept an intended hand edit by "
        "recomputing its content hash. Every loader (lisan-run, lisan-energy, lisan-verify) runs the "
        "same checks.",
        "lisan-netlist check model.int8.netlist.json           # exit 1 and one line per problem",
        "lisan-netlist rehash model.int8.netlist.json --force   # after an intended edit, in place",
        "lisan-netlist rehash edited.netlist.json --out model.edited.netlist.json")
    sub = p.add_subparsers(dest="command", required=True, metavar="{check,rehash}")
    c = sub.add_parser("check", help="list every problem of a netlist, one line each (exit 1 if any)",
                       formatter_class=HelpFormatter,
                       epilog=examples("lisan-netlist check model.int8.netlist.json"))
    c.add_argument("netlist", help="netlist JSON")
    c.add_argument("--quiet", action="store_true", help="print nothing when the netlist is sound")
    r = sub.add_parser("rehash", help="recompute the content hash after an intended edit (the netlist must "
                                      "otherwise pass check)", formatter_class=HelpFormatter,
                       epilog=examples("lisan-netlist rehash model.int8.netlist.json --force",
                                       "lisan-netlist rehash edited.json --out model.edited.netlist.json"))
    r.add_argument("netlist", help="netlist JSON")
    r.add_argument("--out", default=None, help="where to write the rehashed netlist (default: over NETLIST, which "
                                               "needs --force)")
    r.add_argument("--force", action="store_true", help="overwrite an existing file (NETLIST itself included)")
    return p


def read_document(path: Path) -> dict:
    from lisan_deploy.netlist import load_netlist_document

    if path.is_dir():
        raise LisanError(f"{path} is a folder: give a netlist file")
    return load_netlist_document(path)


def check(args) -> int:
    from lisan_deploy.netlist import content_hash, document_problems

    path = Path(args.netlist)
    doc = read_document(path)
    problems = document_problems(doc)
    for problem in problems:
        print(f"{path}: {problem}")
    if problems:
        return 1
    if not args.quiet:
        layers = ", ".join(f"{layer['name']} {layer['size']}" for layer in doc["layers"])
        print(f"{path}: ok ({content_hash(doc)[:19]}, {doc['provenance'].get('env_id', '?')}, "
              f"{doc['fixed_point']['weight_bits']}-bit weights, layers {layers})")
    return 0


def rehash(args) -> int:
    from lisan_deploy.atomic import refuse_existing, write_text_atomic
    from lisan_deploy.netlist import content_hash, document_problems

    path = Path(args.netlist)
    out = Path(args.out) if args.out else path
    if not args.force:  # before reading: the answer does not depend on the content
        refuse_existing(out)
    doc = read_document(path)
    problems = [p for p in document_problems(doc) if not p.startswith("content hash ")]
    if problems:
        raise LisanError(f"{path} is not a sound netlist, so its hash stays as it is: {problems[0]}"
                         + (f" (and {len(problems) - 1} more: lisan-netlist check {path})"
                            if len(problems) > 1 else ""))
    old, new = doc.get("content_hash"), content_hash(doc)
    doc["content_hash"] = new
    write_text_atomic(out, json.dumps(doc, indent=1, allow_nan=False) + "\n")  # the layout save_netlist writes
    print(f"{out}: content hash {new}" + (" (unchanged)" if old == new else f" (was {old})"))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return check(args) if args.command == "check" else rehash(args)


def entry() -> int:
    return run_main("lisan-netlist", main)


if __name__ == "__main__":
    sys.exit(entry())
