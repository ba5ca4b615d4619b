"""Xylo's neuron model (ActorConfig.neuron_model, lisan_deploy.config.NeuronModel): an actor trained with
the bias on the voltage and the lateral term as a decaying current maps onto Xylo with rounding as the
only change. Its rates and spikes against the numpy engine's xylo-v2 profile (the integers xylosim
runs, tests/test_xylo.py), beside the paper's neuron on the same weights; the configuration on disk;
and the targets of the paper's neuron refusing it in one line. The dynamics themselves are checked by
hand and against the per-timestep reference in tests/test_neurons.py."""

import numpy as np
import pytest
import torch

from lisan_deploy.cli import run_main
from lisan_deploy.cli.train import main as train_main
from lisan_deploy.config import ActorConfig, NeuronModel, preset_config
from lisan_deploy.errors import LisanError
from lisan_deploy.exporters.xylo import xylo_fidelity
from lisan_deploy.netlist import build_xylo_netlist
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training.actor_spec import spec_from_actor


def xylo_sized_actor(model: str, seed: int = 0):
    """lisan-xylo at 64 + 48 hidden neurons, lateral weights twice their initial scale (so that they act)."""
    torch.manual_seed(seed)
    actor = build_actor(preset_config("lisan-xylo", obs_dim=11, act_dim=3, hidden=(64, 48), neuron_model=model))
    actor.obs_norm.update(np.random.default_rng(seed).normal(0, 1, (200, 11)))
    with torch.no_grad():
        for layer in actor.layers:
            if layer.lateral_weight is not None:
                layer.lateral_weight.mul_(2)
    return actor.eval()


def fidelity(actor) -> dict:
    netlist = build_xylo_netlist(spec_from_actor(actor), 8, {"preset": "lisan-xylo", "env_id": "Hopper-v5"})
    obs = np.random.default_rng(5).normal(0, 1.5, (300, 11)).astype(np.float32)
    return xylo_fidelity(actor, Engine(netlist), obs)


@pytest.mark.parametrize("seed", [0, 1])
def test_an_actor_of_xylos_neuron_keeps_its_rates_on_xylo_and_the_papers_does_not(seed):
    """Measured (seeds 0, 1): Xylo's neuron model, agreement 96.9-99.1 % and rates within 8 % of the float
    actor's; the paper's on the same weights, agreement 87.8-91.8 % and hidden rates about half the chip's."""
    xylo, paper = fidelity(xylo_sized_actor("xylo", seed)), fidelity(xylo_sized_actor("paper", seed))
    for block in xylo["layers"]:
        assert block["agreement"] >= 0.95, block
        assert block["rate_float"] == pytest.approx(block["rate_int"], rel=0.1), block
        assert block["rate_float"] > 0.3  # spikes to agree on (the hidden neurons burst: counts of several)
    for block in paper["layers"][:2]:  # the hidden blocks: the bias site and the lateral site differ
        assert block["rate_float"] < 0.75 * block["rate_int"], block
    assert min(b["agreement"] for b in paper["layers"]) < min(b["agreement"] for b in xylo["layers"]) - 0.03
    assert xylo["action_error_mean"] < paper["action_error_mean"]


def test_the_preset_trains_xylos_neuron_and_the_field_is_written_only_where_it_is_not_the_papers():
    cfg = preset_config("lisan-xylo", obs_dim=11, act_dim=3)
    assert cfg.neuron_model is NeuronModel.XYLO and cfg.to_dict()["neuron_model"] == "xylo"
    assert ActorConfig.from_dict(cfg.to_dict()) == cfg
    assert "neuron_model" not in preset_config("lisan").to_dict()  # checkpoints of the paper's neuron as before
    assert ActorConfig.from_dict(preset_config("lisan").to_dict()).neuron_model is NeuronModel.PAPER
    with pytest.raises(LisanError, match="neuron_model"):
        preset_config("lisan", neuron_model="loihi")


def test_targets_of_the_papers_neuron_refuse_an_actor_of_xylos():
    from lisan_deploy.exporters.onnx_float import build_float_onnx
    from lisan_deploy.fixedpoint.quantize import quantize_actor

    actor = build_actor(preset_config("lisan", hidden=(8, 6), obs_dim=3, act_dim=2, neuron_model="xylo"))
    spec = spec_from_actor(actor)
    for build in (lambda: quantize_actor(spec, 8), lambda: build_float_onnx(spec)):
        with pytest.raises(LisanError, match="neuron model xylo: .* runs the paper's neuron"):
            build()
    pytest.importorskip("nir")
    from lisan_deploy.exporters.nir_export import nir_graph

    with pytest.raises(LisanError, match="NIR's CubaLIF runs the paper's neuron"):
        nir_graph(actor)


def test_an_unknown_neuron_model_is_one_line(tmp_path, capsys):
    code = run_main("lisan-train", train_main, ["--env", "pendulum", "--neuron-model", "loihi", "--steps", "10",
                                                "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert code != 0 and len(err.splitlines()) == 1 and "loihi" in err and "paper, xylo" in err
    assert not (tmp_path / "run").exists()
