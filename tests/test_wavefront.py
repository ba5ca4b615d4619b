"""runtime/wavefront.py against the per-layer specification (IntegerLIF.run), integer for integer.

The export configurations are compared with the integer ONNX model in tests/test_onnx_export.py;
these are the corner cases built by hand: lateral layers whose weights are all zero, soft reset
without lateral weights, one layer, T = 1, saturation, and batch sizes that alternate (buffer reuse).
"""

import numpy as np
import pytest

from lisan_deploy.fixedpoint.bounds import layer_bounds
from lisan_deploy.fixedpoint.lif import IntegerLIF, lateral_mask
from lisan_deploy.runtime.wavefront import Wavefront, wavefront_supported


def make_layer(rng, name, m, n, reset, topology="none", zero_lateral=False, shift=0, state_scale=1):
    lat = None
    if topology != "none":
        lat = rng.integers(-40, 41, (n, n)).astype(np.int8) * lateral_mask(n, topology, 4)
        lat = np.zeros_like(lat) if zero_lateral else lat.astype(np.int8)
    return IntegerLIF(
        name=name, weights=rng.integers(-90, 91, (n, m)).astype(np.int8),
        bias=rng.integers(-200, 200, n).astype(np.int32) * state_scale,
        threshold=rng.integers(80, 400, n).astype(np.int32), current_decay=2048, voltage_decay=3072,
        reset=reset, scale=np.ones(n, np.float32), weight_shift=shift,
        reset_decrement=rng.integers(100, 600, n).astype(np.int32) if reset == "soft" else None,
        lateral_topology=topology, lateral_k=4 if topology == "band" else 0, lateral_weights=lat)


def per_layer(layers, x):
    out = []
    for layer in layers:
        x = layer.run(x)
        out.append(x)
    return out


CASES = {
    "hard-zero-lateral": ("hard", ["full", "full"], True, 0),
    "soft-no-lateral": ("soft", ["none", "none", "none"], False, 0),
    "soft-lateral-mixed": ("soft", ["band", "none", "full"], False, 0),
    "hard-one-layer": ("hard", ["none"], False, 0),
    "soft-saturating": ("soft", ["full", "none"], False, 10),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("timesteps", [1, 2, 5])
def test_wavefront_equals_per_layer(case, timesteps):
    reset, topologies, zero_lateral, shift = CASES[case]
    rng = np.random.default_rng(len(case) * 10 + timesteps)
    sizes = [12, 9, 7, 5][: len(topologies) + 1]
    layers = tuple(make_layer(rng, f"l{i}", sizes[i], sizes[i + 1], reset, topo, zero_lateral, shift if i == 0 else 0)
                   for i, topo in enumerate(topologies))
    assert wavefront_supported(layers)
    wf = Wavefront(layers, timesteps, [layer_bounds(layer, 1, timesteps) for layer in layers])
    if case == "soft-saturating":
        assert any(layer.saturation_reachable(timesteps)[0] for layer in layers)
    fired = 0
    for batch in (1, 6, 1, 3, 6):  # plans are reused across calls and kept per batch size
        x = (rng.random((timesteps, batch, sizes[0])) < 0.4).astype(np.int32)
        want = per_layer(layers, x)
        got = wf.run(x)
        assert len(got) == len(layers)
        for g, w in zip(got, want):
            assert g.shape == w.shape and g.dtype == np.float32 and np.array_equal(g, w)
        fired += sum(int(w.sum()) for w in want)
    assert fired > 0  # the comparison sees spikes


def test_wavefront_refuses_mixed_resets():
    rng = np.random.default_rng(0)
    layers = (make_layer(rng, "a", 4, 3, "hard"), make_layer(rng, "b", 3, 2, "soft"))
    assert not wavefront_supported(layers)
    with pytest.raises(ValueError, match="cannot run as one wavefront"):
        Wavefront(layers, 3, [layer_bounds(layer, 1, 3) for layer in layers])
