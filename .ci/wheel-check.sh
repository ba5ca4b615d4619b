#!/usr/bin/env bash
# The project as a user gets it: build the wheel, install it (not editable) into a fresh virtual
# environment with the lock and the `train` extra only, and from a folder outside the checkout (so that
# nothing is imported from the source tree) run every console script's --help and a small pipeline:
# export a shipped actor, one closed-loop episode, verify the log, energy, inspect, netlist check and a
# report of the shipped sweep record. Fails on the first step that fails.
#
#   .ci/wheel-check.sh [REPO]     # REPO: the checkout to build (default: the one holding this script)
#
# The wheel is built from a copy of the files git tracks or would track (not ignored), so that a build/
# folder or other leftovers in the checkout cannot reach it. Everything lives in a temporary folder,
# removed at the end (KEEP=1 keeps it).
set -euo pipefail
REPO="$(cd "${1:-$(dirname "$0")/..}" && pwd)"
PYTHON="${PYTHON:-python3}"
TMP="$(mktemp -d "${TMPDIR:-/tmp}/lisan-wheel-check.XXXXXX")"
[ "${KEEP:-0}" = 1 ] || trap 'rm -rf "$TMP"' EXIT
START=$SECONDS
step() { echo "== wheel check [$((SECONDS - START)) s]: $*"; }

step "copy $REPO's source files"
"$PYTHON" - "$REPO" "$TMP/src" <<'PY'
import shutil, subprocess, sys
from pathlib import Path
repo, dest = Path(sys.argv[1]), Path(sys.argv[2])
listed = subprocess.run(["git", "-C", str(repo), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                        check=True, capture_output=True).stdout.decode()
for name in filter(None, listed.split("\0")):
    if (repo / name).is_file():
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(repo / name, dest / name)
PY

step "build the wheel"
"$PYTHON" -m venv "$TMP/venv"
V="$TMP/venv/bin"
"$V/pip" wheel -q --no-deps -w "$TMP/dist" "$TMP/src"
WHEEL="$(ls "$TMP"/dist/lisan_deploy-*.whl)"
echo "$WHEEL"

step "every module and data file is in the wheel"
"$V/python" - "$WHEEL" "$TMP/src" <<'PY'
import sys, zipfile
from pathlib import Path
wheel, src = sys.argv[1], Path(sys.argv[2])
names = set(zipfile.ZipFile(wheel).namelist())
# The repository's folders and the names they install as (pyproject.toml's package-dir).
mapping = {"lisan_deploy": "lisan_deploy", "training": "lisan_deploy/training",
           "exporters": "lisan_deploy/exporters", "runtime": "lisan_deploy/runtime"}
missing = [f"{installed}/{f.relative_to(src / folder).as_posix()}"
           for folder, installed in mapping.items() for f in sorted((src / folder).rglob("*"))
           if f.suffix in (".py", ".cpp", ".json") and "__pycache__" not in f.parts]
missing = [name for name in missing if name not in names]
if missing:
    sys.exit("not in the wheel: " + ", ".join(missing))
print(f"{len(names)} files: every .py, .cpp and .json of {', '.join(f'{k}/' for k in mapping)}")
PY

step "install it (not editable) with the train extra, under the lock"
"$V/pip" install -q -c "$REPO/constraints.txt" "$WHEEL[train]"

mkdir "$TMP/work"
cd "$TMP/work"   # outside the checkout: the installed package, not the source tree, is what runs
step "the package imports from the installed wheel"
"$V/python" - <<'PY'
import importlib.metadata as md, json
import lisan_deploy, lisan_deploy.exporters, lisan_deploy.report, lisan_deploy.runtime, lisan_deploy.training
from lisan_deploy.training.native import SOURCE
direct = md.distribution("lisan-deploy").read_text("direct_url.json")
assert not (direct and json.loads(direct).get("dir_info", {}).get("editable")), "an editable install"
for mod in (lisan_deploy, lisan_deploy.exporters, lisan_deploy.report, lisan_deploy.runtime, lisan_deploy.training):
    assert "site-packages" in mod.__file__, mod.__file__
assert SOURCE.is_file(), SOURCE
print("lisan_deploy", lisan_deploy.__version__, "from", lisan_deploy.__file__)
PY

step "every console script's --help"
SCRIPTS="$("$V/python" -c "import importlib.metadata as md; print(' '.join(sorted(e.name for e in md.distribution('lisan-deploy').entry_points if e.group == 'console_scripts')))")"
for s in $SCRIPTS; do
    "$V/$s" --help > "help-$s.txt" 2>&1 || { echo "$s --help failed:"; cat "help-$s.txt"; exit 1; }
    echo "$s --help: $(wc -l < "help-$s.txt") lines"
done

ACTOR="$REPO/examples/hopper-lisan-int8/actor.pt"
step "lisan-export --int8 $ACTOR"
"$V/lisan-export" "$ACTOR" --int8 --out out --name actor --calibration-episodes 1 --max-steps 200
step "lisan-netlist check"
"$V/lisan-netlist" check out/actor.int8.netlist.json
step "lisan-run: one closed-loop episode"
"$V/lisan-run" out/actor.int8.netlist.json --env hopper --episodes 1 --max-steps 200 --log out/run.mcap
step "lisan-verify against the trained actor"
"$V/lisan-verify" out/run.mcap --against "$ACTOR"
step "lisan-energy"
"$V/lisan-energy" out/actor.int8.netlist.json --log out/run.mcap
step "lisan-inspect"
"$V/lisan-inspect" out/run.mcap
step "lisan-report of the shipped sweep record"
"$V/lisan-report" "$REPO/benchmarks/results/table2-hopper" --out report --quiet
for f in table2.md table2.csv curves.png neurons.png; do
    [ -s "report/$f" ] || { echo "lisan-report wrote no report/$f"; exit 1; }
done
step "passed"
