"""`lisan-run` in closed loop on Hopper-v5: the MCAP log it writes, read back by the mcap library itself.

What each log is checked against is independent of the writer: the run's own --json report, the
netlist file on disk, Gymnasium's dt, the numpy engine re-run on the logged observations, and the
log of the other backend.
"""

import base64
import json

import gymnasium as gym
import numpy as np
import pytest

from _lisan_run_common import logged_runs, read_mcap, run
from lisan_deploy import __version__
from lisan_deploy.netlist import load_netlist
from lisan_deploy.runtime.engine import Engine


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return logged_runs(tmp_path_factory)


@pytest.fixture(scope="module")
def log(runs):
    return read_mcap(runs.numpy)


def by_topic(log, topic):
    return [(t, pub, json.loads(data)) for top, _, t, pub, _, data in log.messages if top == topic]


def test_log_reads_completely_and_counts_match_the_run(runs, log):
    episodes = runs.report["episodes"]
    assert len(episodes) == 2 and [e["seed"] for e in episodes] == [0, 1]
    steps = sum(e["length"] for e in episodes)
    assert 0 < steps <= 120
    counts = {}
    for topic, *_ in log.messages:
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == {"/step": steps, "/spikes": steps, "/episode": 2}
    # The summary section agrees with what was iterated.
    stats = log.summary.statistics
    assert stats.message_count == steps * 2 + 2
    assert {log.summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()} == counts
    assert log.header.profile == "lisan-run" and log.header.library == f"lisan-deploy/{__version__}"
    assert {c.topic: (c.message_encoding, log.summary.schemas[c.schema_id].encoding)
            for c in log.summary.channels.values()} == {t: ("json", "jsonschema") for t in counts}

    # /episode messages carry what the run reported.
    logged = [m for _, _, m in by_topic(log, "/episode")]
    for e, m in zip(episodes, logged):
        assert {k: m[k] for k in ("episode", "seed", "return", "length", "terminated", "spikes", "synops")} == \
               {k: e[k] for k in ("episode", "seed", "return", "length", "terminated", "spikes", "synops")}
    # /step messages: consecutive steps of each episode, rewards summing to the reported return.
    step_msgs = [m for _, _, m in by_topic(log, "/step")]
    for e in episodes:
        mine = [m for m in step_msgs if m["episode"] == e["episode"]]
        assert [m["step"] for m in mine] == list(range(e["length"]))
        assert sum(m["reward"] for m in mine) == pytest.approx(e["return"], rel=1e-12, abs=1e-9)
        assert mine[-1]["terminated"] == e["terminated"]
        assert mine[-1]["terminated"] or mine[-1]["truncated"]
        assert not any(m["terminated"] or m["truncated"] for m in mine[:-1])
    spike_msgs = [m for _, _, m in by_topic(log, "/spikes")]
    assert [(m["episode"], m["step"]) for m in spike_msgs] == [(m["episode"], m["step"]) for m in step_msgs]
    for e in episodes:
        assert sum(m["synops"] for m in spike_msgs if m["episode"] == e["episode"]) == e["synops"]


def test_attachment_and_metadata_identify_the_run(runs, log):
    raw = runs.ex.netlist.read_bytes()
    assert len(log.attachments) == 1
    name, media_type, *_, data = log.attachments[0]
    assert (name, media_type) == ("netlist.json", "application/json")
    assert data == raw
    meta = log.metadata["lisan-run"]
    assert meta["netlist_content_hash"] == json.loads(raw)["content_hash"] == runs.report["netlist_content_hash"]
    assert meta["env_id"] == "Hopper-v5"
    assert meta["seed"] == "0" and meta["episodes"] == "2" and meta["max_steps"] == "60"
    assert meta["backend"] == "numpy"
    assert meta["toolkit_version"] == __version__
    assert meta["netlist_file"] == runs.ex.netlist.name


def test_log_times_advance_by_env_dt_across_episodes(runs, log):
    env = gym.make("Hopper-v5")
    dt_ns = int(round(env.unwrapped.dt * 1e9))
    env.close()
    assert dt_ns == 8_000_000
    steps = by_topic(log, "/step")
    times = np.array([t for t, _, _ in steps])
    assert times[0] == 0
    assert np.all(np.diff(times) == dt_ns)  # strictly increasing, across the episode boundary too
    assert all(t == pub for t, pub, _ in steps)
    assert [t for t, _, _ in by_topic(log, "/spikes")] == times.tolist()
    lengths = np.cumsum([e["length"] for e in runs.report["episodes"]])
    assert [t for t, _, _ in by_topic(log, "/episode")] == (lengths * dt_ns).tolist()


def test_inspect_json_agrees_with_the_run(runs):
    res = run("lisan-inspect", runs.numpy, "--json", cwd=runs.ex.dir)
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    steps = sum(e["length"] for e in runs.report["episodes"])
    assert s["complete"] is True and s["problem"] is None
    assert {c["topic"]: c["messages"] for c in s["channels"]} == {"/step": steps, "/spikes": steps, "/episode": 2}
    assert [e["return"] for e in s["episodes"]] == [e["return"] for e in runs.report["episodes"]]
    assert [e["length"] for e in s["episodes"]] == [e["length"] for e in runs.report["episodes"]]
    assert s["attachments"] == ["netlist.json"]
    assert s["metadata"]["lisan-run"]["netlist_content_hash"] == runs.report["netlist_content_hash"]
    assert s["time_span_s"] == pytest.approx([0.0, steps * 0.008])


def unpack(entry):
    bits = np.frombuffer(base64.b64decode(entry["bits"]), np.uint8)
    T, N = entry["timesteps"], entry["neurons"]
    assert bits.size == (T * N + 7) // 8
    return np.unpackbits(bits, bitorder="little")[: T * N].reshape(T, N)


def test_spike_bits_reproduce_the_engine(runs, log):
    netlist = load_netlist(runs.ex.netlist)
    engine = Engine(netlist)
    steps = [m for _, _, m in by_topic(log, "/step")]
    spikes = [m for _, _, m in by_topic(log, "/spikes")]
    for k in (0, 1, len(steps) // 2, len(steps) - 1):
        obs = np.asarray(steps[k]["obs"])
        res = engine.run(obs[None])
        assert steps[k]["action"] == res.action[0].tolist()
        assert steps[k]["action_int"] == res.action_int[0].tolist()
        assert steps[k]["obs_int"] == res.obs_int[0].tolist()
        layers = {e["name"]: e for e in spikes[k]["layers"]}
        expected = dict(zip([layer.name for layer in netlist.layers], res.spikes))
        if netlist.encoder.coding != "pop":
            expected["encoder"] = res.encoder
        assert set(layers) == set(expected)
        for name, raster in expected.items():
            got = unpack(layers[name])
            assert got.shape == raster[:, 0].shape
            np.testing.assert_array_equal(got, raster[:, 0], err_msg=f"step {k} layer {name}")
            assert layers[name]["count"] == int(raster[:, 0].sum()) == spikes[k]["counts"][name]
    # The closed loop is deterministic: the next observation is what the env returns for the logged action.
    env = gym.make("Hopper-v5")
    obs, _ = env.reset(seed=0)
    for m in steps[:5]:
        np.testing.assert_array_equal(obs, np.asarray(m["obs"]))
        obs, reward, *_ = env.step(np.asarray(m["action"], np.float32))
        assert reward == m["reward"]
    env.close()


def test_numpy_and_onnx_logs_are_identical_but_for_the_backend(runs, log):
    other = read_mcap(runs.onnx)
    assert runs.onnx_report["episodes"] == runs.report["episodes"]
    assert len(other.messages) == len(log.messages)
    for a, b in zip(log.messages, other.messages):
        assert a == b  # topic, schema, log and publish time, sequence, data bytes
    assert other.attachments == log.attachments
    assert {c.topic: (c.message_encoding, other.summary.schemas[c.schema_id].data)
            for c in other.summary.channels.values()} == \
           {c.topic: (c.message_encoding, log.summary.schemas[c.schema_id].data)
            for c in log.summary.channels.values()}
    ma, mb = dict(log.metadata["lisan-run"]), dict(other.metadata["lisan-run"])
    assert (ma.pop("backend"), mb.pop("backend")) == ("numpy", "onnx")
    assert ma == mb
    assert set(log.metadata) == set(other.metadata) == {"lisan-run", "versions"}  # docs/mcap-log.md
    assert log.metadata["versions"] == other.metadata["versions"]  # one environment ran both
