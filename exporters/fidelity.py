"""How closely a fixed-point netlist follows its float actor: spikes and actions on the same observations."""

from __future__ import annotations

import numpy as np
import torch


def open_loop_fidelity(actor, engine, obs: np.ndarray) -> dict:
    """Same observations through both: per-layer spike agreement and rates, action error."""
    with torch.no_grad():
        ref = actor.trace(torch.as_tensor(obs, dtype=torch.float32))
    res = engine.run(obs)
    layers = []
    for layer, s_int, s_float in zip(engine.netlist.layers, res.spikes, ref["spikes"]):
        s_float = s_float.numpy()
        layers.append({"layer": layer.name, "agreement": float((s_int == s_float).mean()),
                       "rate_int": float(s_int.mean()), "rate_float": float(s_float.mean())})
    err = np.abs(res.action - ref["action"].numpy())
    enc = {"layer": "encoder", "agreement": float((res.encoder == ref["encoder"].numpy()).mean())}
    return {"encoder": enc, "layers": layers, "action_error_mean": float(err.mean()),
            "action_error_max": float(err.max()), "observations": int(obs.shape[0])}
