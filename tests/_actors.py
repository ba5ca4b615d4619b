"""Actors and observations shared by the export tests (tests/test_onnx_export.py, test_bit_true.py,
test_c_backend.py, test_nir.py, test_fine_tune.py): a seeded Hopper-sized actor per preset, the export
configurations every backend is checked on, and observations that exercise the quantizer's edges.
The Hopper-v5 rollout they start from is the fixture hopper_obs (tests/conftest.py)."""

import dataclasses
import zlib

import numpy as np
import torch

from lisan_deploy.config import preset_config
from lisan_deploy.netlist import Netlist
from lisan_deploy.training.actor import build_actor

OBS_DIM, ACT_DIM = 11, 3  # Hopper-v5


def make_actor(preset, hot=False, **kw):
    torch.manual_seed(zlib.crc32(repr((preset, hot, sorted(kw.items()))).encode()))  # stable across processes
    cfg = preset_config(preset, obs_dim=OBS_DIM, act_dim=ACT_DIM, hidden=(64, 64), **kw)
    actor = build_actor(cfg)
    if hot:  # stronger weights: more spikes and larger states than at initialisation
        for layer in actor.layers:
            layer.ff.weight.data *= 3
    rng = np.random.default_rng(0)
    actor.obs_norm.update(rng.normal(0.5, 2.0, (500, OBS_DIM)) * rng.uniform(0.1, 3, OBS_DIM))
    return actor.eval()


def observations(netlist: Netlist, hopper: np.ndarray, n_random=2000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = netlist.obs_dim
    parts = [rng.normal(0, 1, (n_random // 2, d)), rng.normal(0.5, 8, (n_random // 2, d)), hopper]
    # extreme values, alone in a row and scattered among ordinary values
    specials = np.array([1e6, -1e6, np.inf, -np.inf, 0.0, -0.0, 3.4028235e38, -3.4028235e38, 1e-45, -1e-45, 1e-30])
    parts.append(np.repeat(specials[:, None], d, 1))
    mixed = rng.normal(0, 2, (300, d))
    mask = rng.random(mixed.shape) < 0.3
    mixed[mask] = rng.choice(specials, mask.sum())
    parts.append(mixed)
    # the quantizer's clip boundary t = +-q_max and round-half-even points t = k + 1/2, with float32 neighbours
    g, h = netlist.observation.gain.astype(np.float64), netlist.observation.offset.astype(np.float64)
    q = netlist.observation.q_max
    for target in (q, -q, q - 0.5, -q + 0.5, 0.5, -0.5, 1.5, 100.5, -37.5):
        x0 = ((target - h) / g).astype(np.float32)
        rows = [x0]
        for direction in (np.inf, -np.inf):
            x = x0
            for _ in range(2):
                x = np.nextafter(x, np.float32(direction))
                rows.append(x)
        parts.append(np.stack(rows))
    return np.concatenate([np.asarray(p, np.float32) for p in parts]).astype(np.float32)


CASES = [
    ("lisan", {}), ("popsan", {}), ("popsan-sr", {}), ("popsan-li", {}), ("popsan-ref", {}),
    ("lisan", {"lateral": "band", "lateral_k": 4}), ("lisan", {"coding": "pop"}), ("popsan", {"coding": "pop"}),
    ("popsan-sr", {"hot": True}), ("lisan", {"hot": True, "lateral": "band", "lateral_k": 8}),
    ("popsan", {"obs_norm": False}), ("lisan", {"timesteps": 1, "coding": "pop", "hot": True}),
    ("popsan-sr", {"timesteps": 8, "hot": True}),
]


def saturating(net: Netlist, extra_shift: int, **changes) -> Netlist:
    """The same netlist with a larger weight exponent in the first layer: its current hits +-(2^19 - 1)."""
    # meta={}: a fresh cache of saturation_reachable for the changed layer
    first = dataclasses.replace(net.layers[0], weight_shift=net.layers[0].weight_shift + extra_shift, meta={},
                                **changes)
    return dataclasses.replace(net, layers=(first, *net.layers[1:]))
