"""The float actor's spiking layers as a NIR graph (neuromorphs/NIR), for simulators we did not write.

NIR neurons are continuous-time; this toolkit's are discrete (LISAN eq. 3-5). With a fixed dt the
mapping below reproduces the discrete CUBA neuron exactly under the forward-Euler clients (Norse,
snnTorch, which fixes dt = 1e-4), as measured in ../shared/REFERENCE.md:

    per spiking layer:  Affine(W, b) -> CubaLIF(tau_syn = dt / (1 - a),  w_in = 1 / (1 - a),
                                                tau_mem = dt / (1 - beta), r = 1 / (1 - beta),
                                                v_leak = 0, v_reset = 0, v_threshold = Vth)

so that I(t) = a I(t-1) + W x(t) + b and V(t) = beta V(t-1) + I(t) step by step. NIR defines only a
hard reset; a soft-reset actor records `reset: soft` in the metadata and runs in Norse with its
subtractive reset. The encoder (Gaussian receptive fields and the deterministic integrate-and-fire
coding) and the decoder (spike counts, grouped weights, tanh, action limit) are not NIR primitives:
they travel in the graph's metadata, and `nir_policy.NirPolicy` puts the policy back together. The
actor's whole configuration is there too, as a JSON object in a string (`config`, `config_format`
"json"), which any client parses without Python.

Actors with lateral weights (lisan, popsan-li) use a second layout, because LISAN's lateral term
enters the voltage while a NIR edge into a CubaLIF enters its synaptic current. The current is made
explicit and the CubaLIF passes its input straight through (tau_syn = dt, w_in = 1):

    aff_k = Affine(W, b);  cur_k = Linear(I) fed by aff_k and by cdec_k = Linear(a I) of cur_k;
    lat_k = Linear(W_N) of lif_k;  lif_k = CubaLIF(tau_syn = dt, w_in = 1, tau_mem, r as above) fed by
    cur_k and lat_k

so that cur_k(t) = a cur_k(t-1) + W x(t) + b and lif_k's input is I(t) + W_N O(t-1) (a layer without
lateral weights in such an actor, the output population of one with `output_lateral` false, has no lat_k). The two edges
back into cur_k and lif_k must carry the previous step's value: Norse's executor does so (measured
exact, tests/test_nir.py); NIR itself does not define the delay of a cycle's back edge, so this layout
(`explicit-current/v1`) is verified in Norse only.
"""

from __future__ import annotations

import json

import numpy as np

from lisan_deploy import __version__
from lisan_deploy.config import Architecture
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.encoder import Coding

DT = 1e-4  # snnTorch's fixed import step; Norse takes it as an argument
LAYOUT = "affine-cubalif/v1"
LATERAL_LAYOUT = "explicit-current/v1"
LAYOUTS = (LAYOUT, LATERAL_LAYOUT)


def _require_nir():
    try:
        import nir
    except ImportError:
        raise LisanError("writing NIR needs the nir package: pip install 'lisan-deploy[nir]'") from None
    return nir


def nir_graph(actor, dt: float = DT):
    """A NIRGraph of `actor` (a training.actor.SpikingActor), metadata included."""
    nir = _require_nir()
    cfg = actor.config
    if cfg.architecture is not Architecture.SPIKING:
        raise LisanError(f"a {cfg.preset} actor has no spiking layers to export to NIR")
    lateral = any(layer.lateral_weight is not None for layer in actor.layers)
    if cfg.coding is not Coding.POP_DET:
        raise LisanError(f"coding {cfg.coding.value!r}: "
                         "the NIR export carries the deterministic encoder (pop-det) only")
    if not (cfg.current_decay < 1 and cfg.voltage_decay < 1):
        raise LisanError("decays of 1 have no continuous-time time constant")
    if cfg.hidden_max_spikes > 1:
        raise LisanError(f"hidden_max_spikes {cfg.hidden_max_spikes}: NIR's CubaLIF fires one spike a step")
    cfg.require_papers_neuron("NIR's CubaLIF")
    f32 = lambda t: np.asarray(t.detach().cpu().numpy(), np.float32)  # noqa: E731
    nodes = {"input": nir.Input(input_type=np.array([cfg.in_pop_dim]))}
    edges, prev = [], "input"
    a, beta = cfg.current_decay, cfg.voltage_decay
    for i, layer in enumerate(actor.layers):
        n = layer.ff.weight.shape[0]
        full = lambda v, n=n: np.full(n, v, np.float32)  # noqa: E731
        nodes[f"affine{i}"] = nir.Affine(weight=f32(layer.ff.weight), bias=f32(layer.ff.bias))
        membrane = dict(tau_mem=full(dt / (1 - beta)), r=full(1 / (1 - beta)), v_leak=full(0.0),
                        v_threshold=full(cfg.threshold), v_reset=full(0.0))
        if not lateral:
            nodes[f"lif{i}"] = nir.CubaLIF(tau_syn=full(dt / (1 - a)), w_in=full(1 / (1 - a)), **membrane)
            edges += [(prev, f"affine{i}"), (f"affine{i}", f"lif{i}")]
        else:
            eye = np.eye(n, dtype=np.float32)
            nodes[f"cur{i}"] = nir.Linear(weight=eye)
            nodes[f"cdec{i}"] = nir.Linear(weight=(a * eye).astype(np.float32))
            has_lat = layer.lateral_weight is not None  # none on an output population without (output_lateral)
            if has_lat:
                nodes[f"lat{i}"] = nir.Linear(weight=f32(layer.effective_lateral()))
            nodes[f"lif{i}"] = nir.CubaLIF(tau_syn=full(dt), w_in=full(1.0), **membrane)
            edges += [(prev, f"affine{i}"), (f"affine{i}", f"cur{i}"), (f"cdec{i}", f"cur{i}"), (f"cur{i}", f"cdec{i}"),
                      (f"cur{i}", f"lif{i}")]
            edges += [(f"lat{i}", f"lif{i}"), (f"lif{i}", f"lat{i}")] if has_lat else []
        prev = f"lif{i}"
    nodes["output"] = nir.Output(output_type=np.array([cfg.out_pop_dim]))
    edges.append((prev, "output"))
    norm = actor.obs_norm
    metadata = {
        "producer": f"lisan-deploy {__version__}", "layout": LATERAL_LAYOUT if lateral else LAYOUT, "dt": dt,
        "timesteps": cfg.timesteps,
        "reset": cfg.reset.value, "preset": cfg.preset,
        "config": json.dumps(cfg.to_dict(), sort_keys=True, allow_nan=False), "config_format": "json",
        "obs_norm": bool(cfg.obs_norm), "obs_mean": norm.mean.numpy(), "obs_var": norm.var.numpy(),
        "obs_clip": cfg.obs_clip,
        "encoder_mean": f32(actor.encoder.mean)[0], "encoder_std": f32(actor.encoder.std)[0],
        "encoder_threshold": cfg.encoder_threshold,
        "decoder_weight": f32(actor.decoder.weight), "decoder_bias": f32(actor.decoder.bias),
        "act_limit": cfg.act_limit,
    }
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=metadata)


def write_nir(actor, path) -> None:
    """The graph as a NIR (HDF5) file, written to a temporary file renamed into place."""
    nir = _require_nir()
    from lisan_deploy.atomic import atomic_path

    graph = nir_graph(actor)
    with atomic_path(path) as tmp:
        nir.write(str(tmp), graph)
