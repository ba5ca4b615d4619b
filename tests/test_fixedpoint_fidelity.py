"""Open-loop fidelity of the fixed-point netlist to a real, externally trained actor (PopSAN on HalfCheetah).

The actor is the PopSAN authors' published checkpoint (../shared/external/popsan-halfcheetah); the test is
skipped where that folder is absent. Nothing is trained here.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lisan_deploy.exporters.fidelity import open_loop_fidelity
from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.netlist import build_netlist
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.popsan_import import actor_from_popsan

POPSAN = Path(__file__).resolve().parents[2] / "shared" / "external" / "popsan-halfcheetah"


@pytest.fixture(scope="module")
def popsan():
    if not (POPSAN / "actor_state_dict.pt").is_file() or not (POPSAN / "obs_normalization.json").is_file():
        pytest.skip(f"PopSAN HalfCheetah checkpoint not found at {POPSAN}")
    state = torch.load(POPSAN / "actor_state_dict.pt", map_location="cpu", weights_only=True)
    stats = json.loads((POPSAN / "obs_normalization.json").read_text())
    mean = np.asarray(stats["mean"], np.float32)
    var = np.asarray(stats["var"], np.float32)
    actor = actor_from_popsan(state, mean, var)
    # ~300 observations that the float actor itself visits on HalfCheetah-v5
    import gymnasium as gym

    env = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=0)
    seen = []
    with torch.no_grad():
        for _ in range(300):
            seen.append(obs)
            action = actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    env.close()
    return actor, np.asarray(seen, np.float32)


@pytest.fixture(scope="module")
def fidelity(popsan):
    actor, obs = popsan
    out = {}
    for bits in (8, 4):
        net = build_netlist(spec_from_actor(actor), bits, {"preset": "popsan-ref", "env_id": "HalfCheetah-v5"})
        out[bits] = open_loop_fidelity(actor, Engine(net), obs)
    return out


def test_popsan_actor_is_the_reference_semantics(popsan):
    actor, obs = popsan
    cfg = actor.config
    assert (cfg.preset, cfg.reset, cfg.lateral, cfg.voltage_decay, cfg.current_decay, cfg.timesteps) == \
           ("popsan-ref", "hard", "none", 0.75, 0.5, 5)
    assert cfg.hidden == (256, 256) and cfg.obs_dim == 17 and cfg.act_dim == 6
    assert obs.shape == (300, 17)


def test_8_bit_netlist_follows_the_float_actor(fidelity):
    f = fidelity[8]
    assert f["observations"] == 300
    assert f["encoder"]["agreement"] > 0.99
    out = f["layers"][-1]
    assert out["layer"] == "output" and out["agreement"] > 0.96
    assert all(layer["agreement"] > 0.9 for layer in f["layers"])
    assert f["action_error_mean"] < 0.05
    # the network is active: agreement is not just both sides being silent
    assert 0.05 < out["rate_float"] < 0.95 and abs(out["rate_int"] - out["rate_float"]) < 0.05


def test_4_bit_is_worse_than_8_bit(fidelity):
    f8, f4 = fidelity[8], fidelity[4]
    assert f4["action_error_mean"] > f8["action_error_mean"]
    assert f4["layers"][-1]["agreement"] < f8["layers"][-1]["agreement"]
