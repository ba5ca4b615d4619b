"""Energy of a netlist's inference: per-stage SynOps, neuron updates and MACs priced by an energy
model, beside the dense ANN of the same layer sizes; from the netlist's calibration statistics (an
estimate) or from the spike rasters of a closed-loop log (a measurement)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lisan_deploy.energy import stage_energy_pj
from lisan_deploy.errors import LisanError

from .raster import unpack_layer

KEYS = ("spikes", "synops", "macs", "neuron_updates")


@dataclass(frozen=True)
class EnergyReport:
    """`figures`: the JSON-ready report (`stages`, `totals`, `ann`, `sensitivity`, `model`, `source`,
    `measured`); measured on a log, also SynOps per step, the episode of each step, and whether the log
    was complete."""
    figures: dict
    synops_per_step: np.ndarray | None = None
    episodes: list[int] | None = None
    log_complete: bool = True


def energy_report(netlist, model: dict, log=None, control_rate: float | None = None,
                  netlist_name: str = "the netlist") -> EnergyReport:
    """The energy of one inference of `netlist` under `model`: measured from `log` (the `RunLog` of a
    closed-loop run of this netlist) when given, else the calibration estimate the netlist stores.
    `control_rate`: actions per second (default: 1 / the environment's dt)."""
    if control_rate is None:
        from lisan_deploy.envs import make_env

        control_rate = 1.0 / make_env(netlist.provenance["env_id"]).unwrapped.dt
    if log is not None:
        stages, per_step, episodes = measured_counts(netlist, log)
        source = f"measured on {len(per_step)} steps of {log.path}" + ("" if log.complete else " (TRUNCATED)")
        figures = dict(report(netlist, stages, model, control_rate, source), measured=True)
        return EnergyReport(figures, per_step, episodes, log.complete)
    if "stages" not in netlist.stats:
        raise LisanError(f"{netlist_name} has no calibration statistics: measure it on a closed-loop log")
    source = f"estimated on calibration ({netlist.stats['calibration']['source']})"
    return EnergyReport(dict(report(netlist, netlist.stats["stages"], model, control_rate, source), measured=False))


def measured_counts(netlist, log) -> tuple[list[dict], np.ndarray, list[int]]:
    """Per-stage means per inference from the logged rasters; SynOps per step; episode of each step."""
    from lisan_deploy.synops import count_per_sample, projections

    rows = projections(netlist)
    T = netlist.timesteps
    names = ["encoder", *[layer.name for layer in netlist.layers]]
    sums = {r["stage"]: dict.fromkeys(KEYS, 0.0) for r in rows}
    per_step, episodes = [], []
    msgs = log.topic("/spikes")
    if not msgs:
        raise LisanError(f"{log.path}: the log holds no /spikes messages")
    for m in msgs:
        by = {e["name"]: e for e in m["layers"]}
        rasters = []
        for name, size in zip(names, [netlist.encoder.size, *[layer.size for layer in netlist.layers]]):
            if name in by:
                rasters.append(unpack_layer(by[name]).reshape(T, 1, size))
            else:  # graded encoder: not a spike raster
                rasters.append(np.zeros((T, 1, size), np.uint8))
        counts = count_per_sample(netlist, rasters[0], rasters[1:], rows)
        step_synops = 0
        for stage, c in counts.items():
            for k in KEYS:
                sums[stage][k] += float(c[k][0])
            step_synops += int(c["synops"][0])
        per_step.append(step_synops)
        episodes.append(m["episode"])
    n = len(msgs)
    out = []
    for r in rows:
        out.append(dict(r, **{f"{k}_per_inference": sums[r["stage"]][k] / n for k in KEYS}))
    return out, np.asarray(per_step), episodes


def report(netlist, stages: list[dict], model: dict, control_rate: float, source: str) -> dict:
    from lisan_deploy.synops import ann_macs

    hidden = tuple(layer.size for layer in netlist.layers[:-1])
    ann = ann_macs(netlist.obs_dim, hidden, netlist.act_dim)
    ann_macs_total = sum(r["macs"] for r in ann)
    rows = []
    for s in stages:
        c = {k: s[f"{k}_per_inference"] for k in KEYS}
        rows.append(dict(stage=s["stage"], neurons=s["neurons"], synapses=s["synapses"], fan_out=s["fan_out"],
                         **{f"{k}_per_inference": c[k] for k in KEYS}, energy_pj=stage_energy_pj(c, model, s["stage"])))
    snn = sum(r["energy_pj"] for r in rows)
    synop_pj = sum(r["synops_per_inference"] for r in rows) * model["synop_pj"]
    ann_fp32 = ann_macs_total * model["ann_fp32_mac_pj"]
    ann_int8 = ann_macs_total * model["ann_int8_mac_pj"]
    return {
        "source": source, "model": {k: model[k] for k in model if k != "assumptions"},
        "assumptions": model.get("assumptions", []), "stages": rows,
        "totals": {
            "synops_per_inference": sum(r["synops_per_inference"] for r in rows),
            "neuron_updates_per_inference": sum(r["neuron_updates_per_inference"] for r in rows),
            "macs_per_inference": sum(r["macs_per_inference"] for r in rows),
            "energy_pj_per_inference": snn, "energy_uj_per_1000_steps": snn * 1000 / 1e6,
            "control_rate_hz": control_rate, "power_uw": snn * control_rate / 1e6,
        },
        "ann": {"shape": [netlist.obs_dim, *hidden, netlist.act_dim], "macs_per_inference": ann_macs_total,
                "fp32_pj_per_inference": ann_fp32, "int8_pj_per_inference": ann_int8,
                "snn_over_ann_fp32": snn / ann_fp32 if ann_fp32 else None,
                "snn_over_ann_int8": snn / ann_int8 if ann_int8 else None},
        # SynOps scale with the firing rate; neuron updates and MACs do not.
        "sensitivity": {"energy_pj_at_measured_rate": snn, "energy_pj_at_2x_rate": snn + synop_pj,
                        "energy_pj_at_half_rate": snn - synop_pj / 2},
    }


def format_report(r: dict, name: str) -> str:
    """The table in the commands' one convention: nJ per inference (as lisan-export), uJ per episode (as
    lisan-run); the JSON keeps the model's own unit, pJ (`*_pj`)."""
    nj = 1e-3  # pJ -> nJ
    lines = []
    lines.append(f"{name}: {r['source']}; energy model {r['model']['name']}")
    lines.append(f"  {r['model']['citation']}")
    lines.append(f"{'stage':<18}{'neurons':>8}{'synapses':>10}{'spikes':>9}{'SynOps':>11}{'updates':>9}{'MACs':>7}"
          f"{'energy nJ':>11}")
    for s in r["stages"]:
        lines.append(f"{s['stage']:<18}{s['neurons']:>8}{s['synapses']:>10}{s['spikes_per_inference']:>9.1f}"
              f"{s['synops_per_inference']:>11.1f}{s['neuron_updates_per_inference']:>9.0f}{s['macs_per_inference']:>7.0f}"
              f"{s['energy_pj'] * nj:>11.3f}")
    t, a = r["totals"], r["ann"]
    lines.append(f"{'total per inference':<18}{'':>8}{'':>10}{'':>9}{t['synops_per_inference']:>11.1f}"
          f"{t['neuron_updates_per_inference']:>9.0f}{t['macs_per_inference']:>7.0f}"
          f"{t['energy_pj_per_inference'] * nj:>11.3f}")
    lines.append(f"per 1000-step episode: {t['energy_uj_per_1000_steps']:.3f} uJ; "
          f"at {t['control_rate_hz']:.0f} actions/s: "
          f"{t['power_uw']:.3f} uW")
    lines.append(f"dense ANN {a['shape']} ({a['macs_per_inference']} MACs per inference): fp32 "
          f"{a['fp32_pj_per_inference'] * nj:.2f} nJ (SNN/ANN {a['snn_over_ann_fp32']:.3f}), int8 "
          f"{a['int8_pj_per_inference'] * nj:.2f} nJ (SNN/ANN {a['snn_over_ann_int8']:.3f})")
    lines.append("  fp32 ANN: the float network this SNN replaces on a GPU-like target; "
          "int8 ANN: the fair comparison for an "
          "integer chip")
    s = r["sensitivity"]
    rate = "as measured" if r.get("measured") else "at the calibration estimate"
    lines.append(f"sensitivity to firing rate: {s['energy_pj_at_half_rate'] * nj:.2f} nJ at half, "
          f"{s['energy_pj_at_measured_rate'] * nj:.2f} nJ {rate}, "
          f"{s['energy_pj_at_2x_rate'] * nj:.2f} nJ at twice the rate")
    for line in r["assumptions"]:
        lines.append(f"  assumption: {line}")
    return "\n".join(lines)


def plot_energy(r: dict, path: str, per_step: np.ndarray | None, episodes, name: str = "", log_path: str | None = None
         ) -> None:
    """Energy per inference by stage against the dense ANN (int8, fp32), titled with the netlist and the
    source of the counts; with a log, SynOps per action over its first episode."""
    from lisan_deploy.plotting import pyplot, save_figure

    plt = pyplot()

    n_ax = 2 if per_step is not None else 1
    fig, axes = plt.subplots(1, n_ax, figsize=(6 * n_ax, 4.2), squeeze=False)
    ax = axes[0, 0]
    bottom = 0.0
    for s in r["stages"]:
        ax.bar(0, s["energy_pj"] / 1000, bottom=bottom, label=f"SNN: {s['stage']}")
        bottom += s["energy_pj"] / 1000
    ann = r["ann"]
    ax.bar(1, ann["int8_pj_per_inference"] / 1000, color="0.85", edgecolor="0.2", hatch="//",
           label="dense ANN, int8 MACs")
    ax.bar(2, ann["fp32_pj_per_inference"] / 1000, color="0.55", edgecolor="0.2", hatch="\\\\",
           label="dense ANN, fp32 MACs")
    for x, v in ((0, bottom), (1, ann["int8_pj_per_inference"] / 1000), (2, ann["fp32_pj_per_inference"] / 1000)):
        ax.annotate(f"{v:.2f} nJ", (x, v), xytext=(0, 2), textcoords="offset points", ha="center", fontsize=7)
    ax.set_xticks([0, 1, 2], ["SNN (this netlist)", "ANN int8", "ANN fp32"])
    ax.set_ylabel("energy per inference (nJ)")
    ax.set_title(f"energy model {r['model']['name']}; ANN {ann['shape']}", fontsize=9)
    ax.legend(fontsize=7)
    if per_step is not None:
        ax2 = axes[0, 1]
        first = np.asarray(episodes) == episodes[0]
        ax2.plot(per_step[first], lw=0.8, label=f"episode {episodes[0]}")
        ax2.set_xlabel("environment step of the first episode")
        ax2.set_ylabel("SynOps per action")
        ax2.set_title("SynOps per action, measured from the logged spikes", fontsize=9)
        ax2.legend(fontsize=7)
    source = r["source"].replace(str(log_path), Path(log_path).name) if log_path else r["source"]
    fig.suptitle(f"{name or 'netlist'}: energy per inference ({source})", fontsize=10)
    save_figure(fig, path, dpi=110)

