#!/usr/bin/env bash
# Every figure of a shipped actor, from its checkpoint: export, 10 closed-loop episodes with an MCAP log,
# verification against the float actor, energy (estimated and measured), fidelity at 8/6/4 bits and the
# float actor's own sensitivity to weight noise. Outputs: benchmarks/results/<name>-*.txt
#
#     bash benchmarks/shipped_figures.sh examples/hopper-lisan/actor.pt lisan-hopper [WORKDIR]
set -euo pipefail
ckpt=$1; name=$2; work=${3:-runs/figures-$name}
versions() { python -c "from lisan_deploy.provenance import versions_line; print(versions_line())"; }
res=benchmarks/results
mkdir -p "$work" "$res"
cp "$ckpt" "$work/$name.pt"
{ versions; lisan-export --int8 "$work/$name.pt" --out "$work" --force; } | tee "$res/$name-export.txt"
net="$work/$name.int8.netlist.json"
{ versions; lisan-run "$net" --episodes 10 --seed 0 --log "$work/run.mcap" --force; } | tee "$res/$name-run.txt"
{ versions; lisan-verify "$work/run.mcap" --against "$work/$name.pt" --closed-loop --plot "$work/verify.png"; } | tee "$res/$name-verify.txt"
{ versions; lisan-energy "$net"; } | tee "$res/$name-energy-estimated.txt"
{ versions; lisan-energy "$net" --log "$work/run.mcap"; } | tee "$res/$name-energy-measured.txt"
python benchmarks/fidelity.py --checkpoint "$work/$name.pt" --json "$res/fidelity-$name.json" | tee "$res/fidelity-$name.txt"
python benchmarks/sensitivity.py --checkpoint "$work/$name.pt" --returns 10 | tee "$res/sensitivity-$name.txt"
