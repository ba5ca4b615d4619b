"""The netlist's spike, SynOp and energy statistics on calibration observations."""

from __future__ import annotations

from lisan_deploy.energy import ENERGY_MODELS, stage_energy_pj
from lisan_deploy.synops import ann_macs, count_per_sample, projections


def spike_statistics(netlist, engine_result, hidden: tuple[int, ...], source: str) -> dict:
    """Per-stage means per inference over a batch of engine results, energy under every model, ANN."""
    counts = count_per_sample(netlist, engine_result.encoder, engine_result.spikes)
    rows = []
    for row in projections(netlist):
        c = {k: float(v.mean()) for k, v in counts[row["stage"]].items()}
        rows.append(dict(row, **{f"{k}_per_inference": round(v, 3) for k, v in c.items()}))
    totals = {k: sum(r[f"{k}_per_inference"] for r in rows) for k in ("synops", "macs", "neuron_updates")}
    ann = ann_macs(netlist.obs_dim, hidden, netlist.act_dim)
    ann_total = sum(r["macs"] for r in ann)
    energy = {}
    for name, model in ENERGY_MODELS.items():
        snn = sum(stage_energy_pj({k: r[f"{k}_per_inference"] for k in ("synops", "macs", "neuron_updates")}, model,
                                  r["stage"]) for r in rows)
        energy[name] = {
            "citation": model["citation"], "assumptions": model["assumptions"],
            "snn_pj_per_inference": round(snn, 2),
            "ann_fp32_pj_per_inference": round(ann_total * model["ann_fp32_mac_pj"], 2),
            "ann_int8_pj_per_inference": round(ann_total * model["ann_int8_mac_pj"], 2),
        }
    return {
        "calibration": {"source": source, "inferences": int(engine_result.action.shape[0])},
        "stages": rows, "totals_per_inference": totals,
        "ann": {"shape": [netlist.obs_dim, *hidden, netlist.act_dim], "layers": ann, "macs_per_inference": ann_total},
        "energy": energy,
        "assumptions": [
            "spike counts are means over the calibration observations, one inference per observation",
            "SynOps: each spike times its fan-out; graded input counted in MACs (lisan_deploy/synops.py)",
            "all neuron state is reset between inferences, as in the float actor",
        ],
    }
