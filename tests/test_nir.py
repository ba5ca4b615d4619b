"""NIR export verified in two simulators we did not write (Norse, snnTorch).

The graph written by `lisan-export --nir` and read back runs in Norse (every actor) and snnTorch
(hard reset, no lateral weights): every spike of every spiking layer equals the float actor's own
trace, and the decoded actions of exporters.nir_policy.NirPolicy are bit-identical, on 2,000
observations; for popsan, popsan-sr, popsan-ref, stronger weights, T = 8, the shipped Hopper popsan
actor, and with lateral weights (explicit-current layout) lisan, lisan with a band topology, popsan-li
and the shipped Hopper lisan actor.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from _lisan_run_common import assert_one_line_error
from lisan_deploy.training import load_actor
from _actors import make_actor

nir = pytest.importorskip("nir")
pytest.importorskip("norse")
pytest.importorskip("snntorch")

from lisan_deploy.exporters.nir_export import nir_graph, write_nir  # noqa: E402
from lisan_deploy.exporters.nir_policy import NirPolicy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # nirtorch's own, inside both clients


def observations(hopper):
    """300 real Hopper-v5 observations (a random-action rollout) and 1,700 random ones."""
    rng = np.random.default_rng(0)
    return np.concatenate([hopper, rng.normal(0, 1, (850, 11)), rng.normal(0.5, 3, (850, 11))]).astype(np.float32)


def prefix(graph, k: int):
    """The graph cut after spiking layer k (its spikes become the output), metadata kept."""
    kinds = ("affine", "cur", "cdec", "lat", "lif")
    keep = ["input"] + [f"{kind}{i}" for i in range(k + 1) for kind in kinds if f"{kind}{i}" in graph.nodes]
    nodes = {name: graph.nodes[name] for name in keep}
    n = graph.nodes[f"affine{k}"].weight.shape[0]
    nodes["output"] = nir.Output(output_type=np.array([n]))
    edges = [e for e in graph.edges if e[0] in keep and e[1] in keep] + [(f"lif{k}", "output")]
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=graph.metadata)


ACTORS = {"popsan": lambda: make_actor("popsan"), "popsan-sr": lambda: make_actor("popsan-sr"),
          "popsan-ref": lambda: make_actor("popsan-ref"), "popsan-hot": lambda: make_actor("popsan", hot=True),
          "popsan-T8": lambda: make_actor("popsan-sr", timesteps=8, hot=True),
          "shipped-popsan": lambda: load_actor(ROOT / "examples/hopper-popsan/actor.pt")[0],
          "lisan": lambda: make_actor("lisan", hot=True),
          "lisan-band": lambda: make_actor("lisan", lateral="band", lateral_k=4),
          "popsan-li": lambda: make_actor("popsan-li"),
          "shipped-lisan": lambda: load_actor(ROOT / "examples/hopper-lisan/actor.pt")[0]}


@pytest.mark.parametrize("name", list(ACTORS))
def test_every_spike_and_action_equal_in_norse_and_snntorch(tmp_path, hopper_obs, name):
    actor = ACTORS[name]()
    path = tmp_path / "actor.nir"
    write_nir(actor, path)
    graph = nir.read(str(path))
    assert graph.metadata["reset"] == actor.config.reset.value and graph.metadata["timesteps"] == actor.config.timesteps
    obs = observations(hopper_obs)
    with torch.no_grad():
        trace = actor.trace(torch.as_tensor(obs))
        want = actor(torch.as_tensor(obs)).numpy()
    plain = not actor.config.reset.subtracts_threshold and actor.config.lateral == "none"
    sims = ["norse"] + (["snntorch"] if plain else [])
    for sim in sims:
        policy = NirPolicy(graph, sim)
        assert torch.equal(policy.encode(torch.as_tensor(obs)), trace["encoder"])
        for k, layer_spikes in enumerate(trace["spikes"]):
            got = NirPolicy(prefix(graph, k), sim).run_graph(trace["encoder"])
            assert torch.equal(got, layer_spikes), (sim, k, float((got == layer_spikes).float().mean()))
        action, _ = policy(obs)
        assert np.array_equal(action, want), (sim, float(np.abs(action - want).max()))
    assert 0 < trace["spikes"][0].mean() < 1


def test_what_nir_cannot_carry_is_refused_in_one_line(tmp_path):
    from lisan_deploy.errors import LisanError

    with pytest.raises(LisanError, match="Norse only"):
        NirPolicy(nir_graph(make_actor("popsan-li")), "snntorch")
    with pytest.raises(LisanError, match="pop-det"):
        nir_graph(make_actor("popsan", coding="pop"))
    with pytest.raises(LisanError, match="subtractive"):
        NirPolicy(nir_graph(make_actor("popsan-sr")), "snntorch")
    res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.export",
                          str(ROOT / "examples/hopper-lisan-int8/actor.pt"), "--nir", "--out-dir", str(tmp_path)],
                         capture_output=True, text=True)
    assert_one_line_error(res, "lisan-export", "fixed-point checkpoint")
    assert not list(tmp_path.iterdir())


def test_lisan_export_nir_writes_the_graph(tmp_path):
    res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.export",
                          str(ROOT / "examples/hopper-popsan/actor.pt"),
                          "--nir", "--out-dir", str(tmp_path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert str(tmp_path / "actor.nir") in res.stdout and (tmp_path / "actor.float.onnx").is_file()
    meta = nir.read(str(tmp_path / "actor.nir")).metadata
    assert meta["layout"] == "affine-cubalif/v1" and meta["dt"] == 1e-4 and "lisan-deploy" in meta["producer"]


def test_the_graph_reads_back_with_the_formulas_parameters(tmp_path):
    """Node types, shapes, edges and every CubaLIF parameter equal to the mapping of nir_export.py."""
    for preset in ("popsan-sr", "lisan"):
        actor = make_actor(preset)
        write_nir(actor, tmp_path / f"{preset}.nir")
        g = nir.read(str(tmp_path / f"{preset}.nir"))
        cfg, dt = actor.config, g.metadata["dt"]
        a, beta = cfg.current_decay, cfg.voltage_decay
        lateral = cfg.lateral != "none"
        assert g.metadata["layout"] == ("explicit-current/v1" if lateral else "affine-cubalif/v1")
        for i, layer in enumerate(actor.layers):
            aff, lif = g.nodes[f"affine{i}"], g.nodes[f"lif{i}"]
            assert isinstance(aff, nir.Affine) and isinstance(lif, nir.CubaLIF)
            np.testing.assert_array_equal(aff.weight, layer.ff.weight.detach().numpy())
            np.testing.assert_array_equal(aff.bias, layer.ff.bias.detach().numpy())
            n = aff.weight.shape[0]
            want = {"tau_mem": dt / (1 - beta), "r": 1 / (1 - beta), "v_leak": 0.0, "v_reset": 0.0,
                    "v_threshold": cfg.threshold,
                    "tau_syn": dt if lateral else dt / (1 - a), "w_in": 1.0 if lateral else 1 / (1 - a)}
            for field, value in want.items():
                np.testing.assert_array_equal(getattr(lif, field), np.full(n, value, np.float32), err_msg=field)
            if lateral:
                assert {(f"affine{i}", f"cur{i}"), (f"cdec{i}", f"cur{i}"), (f"cur{i}", f"cdec{i}"),
                        (f"cur{i}", f"lif{i}"),
                        (f"lat{i}", f"lif{i}"), (f"lif{i}", f"lat{i}")} <= set(g.edges)
                np.testing.assert_array_equal(g.nodes[f"lat{i}"].weight, layer.effective_lateral().detach().numpy())
                np.testing.assert_array_equal(g.nodes[f"cdec{i}"].weight, (a * np.eye(n)).astype(np.float32))
            else:
                assert (f"affine{i}", f"lif{i}") in g.edges


def test_a_known_inexact_client_is_reported_as_such(hopper_obs):
    """snnTorch's import resets by value: a soft-reset actor is refused, and with allow_inexact it runs,
    says it is not exact, and drifts (measured: 97.6 % output-spike agreement)."""
    from lisan_deploy.errors import LisanError

    actor = make_actor("popsan-sr")
    with pytest.raises(LisanError, match="subtractive"):
        NirPolicy(nir_graph(actor), "snntorch")
    policy = NirPolicy(nir_graph(actor), "snntorch", allow_inexact=True)
    assert policy.exact is False and NirPolicy(nir_graph(actor), "norse").exact is True
    obs = observations(hopper_obs)
    with torch.no_grad():
        want = actor.trace(torch.as_tensor(obs))["spikes"][-1].numpy()
    _, spikes = policy(obs)
    agreement = float((spikes == want).mean())
    assert 0.9 < agreement < 1.0, agreement


def test_nir_of_a_dan_checkpoint_is_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.export", str(ROOT / "examples/hopper-dan/actor.pt"),
                          "--nir", "--out-dir", str(tmp_path)], capture_output=True, text=True)
    assert_one_line_error(res, "lisan-export", "is a DAN actor", "NIR here carries spiking layers",
                          "without --int8/--bits/--nir writes its float ONNX model")
    assert not list(tmp_path.iterdir())
