"""Synaptic operations counted from spike rasters: what an event-driven chip would do per inference.

Conventions (REFERENCE.md, "Energy and SynOp conventions"):
- a SynOp is one weight accumulated into one target neuron because of one spike: SynOps are the sum
  over spikes of the source neuron's fan-out in that projection;
- a projection whose input is graded (the `pop` coding's first layer) is counted in MACs, every
  synapse once per inference (the input is the same at every timestep and is multiplied once);
- a lateral (and soft-reset) projection carries the spikes of timesteps 1..T-1 (a spike at T would
  act only after the inference ends, and the state is reset between inferences);
- the decoder adds each output spike to its counter (one add a spike) and then does act_dim * pop
  integer MACs per inference;
- every neuron (encoder and spiking) updates its state once per timestep.
"""

from __future__ import annotations

import numpy as np


def projections(netlist) -> list[dict]:
    """The static structure: one row per projection with its source, synapse count and fan-out."""
    enc = netlist.encoder
    rows = [{"stage": "encoder", "kind": "neurons", "neurons": enc.size, "synapses": 0, "fan_out": 0}]
    source = "encoder"
    for layer in netlist.layers:
        rows.append({"stage": layer.name, "kind": "graded" if layer.input_shift else "spiking",
                     "source": source, "neurons": layer.size, "synapses": layer.size * layer.fan_in,
                     "fan_out": layer.size})
        if layer.lateral_fan_out:
            rows.append({"stage": f"{layer.name}.lateral", "kind": "lateral", "source": layer.name,
                         "neurons": 0, "synapses": layer.size * layer.lateral_fan_out,
                         "fan_out": layer.lateral_fan_out})
        source = layer.name
    d = netlist.decoder
    rows.append({"stage": "decoder", "kind": "decoder", "source": source, "neurons": 0,
                 "synapses": d.act_dim * d.pop, "fan_out": 1})
    return rows


def count_per_sample(netlist, encoder: np.ndarray, spikes: list[np.ndarray],
                     rows: list[dict] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Per sample (B,) counts for each stage: spikes, synops, macs, neuron_updates.

    `rows` is `projections(netlist)`, computed once by callers that count every step.
    """
    T, B = encoder.shape[:2]
    zeros = np.zeros(B, np.int64)
    graded = netlist.encoder.coding.graded
    rasters = {"encoder": encoder}
    for layer, s in zip(netlist.layers, spikes):
        rasters[layer.name] = s
    out = {}
    for row in rows or projections(netlist):
        stage, kind = row["stage"], row["kind"]
        c = {"spikes": zeros, "synops": zeros, "macs": zeros, "neuron_updates": zeros}
        if kind == "neurons":
            c["spikes"] = zeros if graded else encoder.sum((0, 2), dtype=np.int64)
            c["neuron_updates"] = zeros + (0 if graded else row["neurons"] * T)
        elif kind == "graded":
            c["macs"] = zeros + row["synapses"]
        elif kind == "spiking":
            c["synops"] = rasters[row["source"]].sum((0, 2), dtype=np.int64) * row["fan_out"]
        elif kind == "lateral":
            c["synops"] = rasters[row["source"]][:-1].sum((0, 2), dtype=np.int64) * row["fan_out"]
        elif kind == "decoder":
            c["synops"] = rasters[row["source"]].sum((0, 2), dtype=np.int64)
            c["macs"] = zeros + row["synapses"]
        if stage in rasters and kind != "neurons":
            c["spikes"] = rasters[stage].sum((0, 2), dtype=np.int64)
            c["neuron_updates"] = zeros + row["neurons"] * T
        out[stage] = c
    return out


def ann_macs(obs_dim: int, hidden: tuple[int, ...], act_dim: int) -> list[dict]:
    """The dense ANN of the same layer sizes (the DAN baseline shape): MACs per inference per layer."""
    sizes = (obs_dim, *hidden, act_dim)
    return [{"stage": f"dense{i + 1}", "inputs": m, "outputs": n, "macs": m * n}
            for i, (m, n) in enumerate(zip(sizes[:-1], sizes[1:]))]
