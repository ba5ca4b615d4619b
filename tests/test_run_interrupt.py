"""An interrupted `lisan-run`: SIGKILL leaves every complete chunk readable (lisan-inspect: TRUNCATED, exit 1);
Ctrl-C (SIGINT) finishes the file (summary and footer: a complete log).

Both runs go at once (long runs: 200 episodes of up to 1000 steps) and are stopped once their log has
grown past two 256 KiB chunks plus the netlist attachment.
"""

import json
import signal
import time

import numpy as np
import pytest

from _lisan_run_common import exported, read_mcap, run, start
from lisan_deploy.netlist import load_netlist
from mcap.reader import make_reader
from lisan_deploy.runtime.engine import Engine

CHUNK = 256 * 1024


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    ex = exported(tmp_path_factory)
    threshold = 2 * CHUNK + ex.netlist.stat().st_size
    logs = {"kill": ex.dir / "killed.mcap", "int": ex.dir / "interrupted.mcap"}
    procs = {name: start("lisan-run", ex.netlist, "--env", "hopper", "--episodes", 200, "--max-steps", 1000,
                         "--log", path, cwd=ex.dir) for name, path in logs.items()}
    sig = {"kill": signal.SIGKILL, "int": signal.SIGINT}
    results, deadline = {}, time.monotonic() + 150
    try:
        while len(results) < len(procs):
            assert time.monotonic() < deadline, "the runs' logs did not grow in time"
            for name, p in procs.items():
                if name in results:
                    continue
                assert p.poll() is None, (name, p.communicate())  # must still be running when stopped
                if logs[name].is_file() and logs[name].stat().st_size > threshold:
                    p.send_signal(sig[name])
                    out, err = p.communicate(timeout=60)
                    results[name] = (p.returncode, out, err)
            time.sleep(0.05)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    return ex, logs, results, threshold


def test_killed_run_is_reported_truncated_and_its_chunks_recovered(stopped):
    ex, logs, results, threshold = stopped
    rc, _, _ = results["kill"]
    assert rc == -signal.SIGKILL
    path = logs["kill"]
    assert path.stat().st_size > threshold
    with open(path, "rb") as f:  # no footer, so the mcap library cannot read its summary
        with pytest.raises(Exception):
            make_reader(f).get_summary()

    res = run("lisan-inspect", path, cwd=ex.dir)
    assert res.returncode == 1, res.stderr
    assert "TRUNCATED" in res.stdout and "Traceback" not in res.stderr
    res_json = run("lisan-inspect", path, "--json", cwd=ex.dir)
    assert res_json.returncode == 1
    s = json.loads(res_json.stdout)
    assert s["complete"] is False and s["problem"]
    assert s["chunks"] >= 2 and s["attachments"] == ["netlist.json"]
    counts = {c["topic"]: c["messages"] for c in s["channels"]}

    from lisan_deploy.runtime.mcap_read import read_run_log

    log = read_run_log(path)
    assert not log.complete
    assert log.attachments["netlist.json"][1] == ex.netlist.read_bytes()
    steps, spikes, episodes = log.topic("/step"), log.topic("/spikes"), log.topic("/episode")
    assert counts == {"/step": len(steps), "/spikes": len(spikes), "/episode": len(episodes)}
    # Two chunks' worth of steps at least, and every step's two messages up to a chunk boundary.
    assert len(steps) > 300 and len(episodes) >= 2
    assert 0 <= len(steps) - len(spikes) <= 1
    # The recovered messages are whole: consecutive episodes and steps, as in a complete log.
    k = 0
    for e in episodes:
        mine = steps[k:k + e["length"]]
        assert [(m["episode"], m["step"]) for m in mine] == [(e["episode"], i) for i in range(e["length"])]
        assert sum(m["reward"] for m in mine) == pytest.approx(e["return"], rel=1e-12, abs=1e-9)
        k += e["length"]
    assert [e["seed"] for e in episodes] == list(range(len(episodes)))
    dt = np.diff([t for t, _ in log.messages["/step"]])
    assert np.all(dt == 8_000_000)
    # ... and they are the engine's: its actions and spike counts for the logged observations.
    engine = Engine(load_netlist(ex.netlist))
    idx = np.linspace(0, len(spikes) - 1, 16).astype(int)
    res = engine.run(np.asarray([steps[i]["obs"] for i in idx]))
    np.testing.assert_array_equal(res.action, np.asarray([steps[i]["action"] for i in idx], np.float32))
    for j, i in enumerate(idx):
        assert spikes[i]["counts"]["output"] == int(res.spikes[-1][:, j].sum())


def test_ctrl_c_finishes_the_log(stopped):
    ex, logs, results, threshold = stopped
    rc, _, err = results["int"]
    assert rc == 130, err
    assert "Traceback" not in err and "interrupted" in err
    path = logs["int"]
    log = read_mcap(path)  # the indexed reader: summary and footer are there
    assert log.summary is not None and log.summary.statistics is not None
    counts = {}
    for topic, *_ in log.messages:
        counts[topic] = counts.get(topic, 0) + 1
    assert {log.summary.channels[c].topic: n for c, n in log.summary.statistics.channel_message_counts.items()} \
        == counts
    assert counts["/step"] > 300 and abs(counts["/step"] - counts["/spikes"]) <= 1 and counts["/episode"] >= 2
    assert log.attachments[0][-1] == ex.netlist.read_bytes()
    res = run("lisan-inspect", path, cwd=ex.dir)
    assert res.returncode == 0, res.stderr
    assert "complete" in res.stdout.splitlines()[0] and "TRUNCATED" not in res.stdout


def test_ctrl_c_reports_the_finished_episodes_and_marks_the_log(stopped):
    ex, logs, results, _ = stopped
    rc, out, err = results["int"]
    path = logs["int"]
    log = read_mcap(path)
    finished = [json.loads(data) for topic, *_, data in log.messages if topic == "/episode"]
    assert len(finished) >= 2
    # The table of the finished episodes, their mean and the log's path, as a run that ends prints them.
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["episode", "seed", "return"], out
    rows = [line.split() for line in lines[1:1 + len(finished)]]
    assert [(int(r[0]), int(r[1]), float(r[2]), int(r[3])) for r in rows] == \
           [(e["episode"], e["seed"], round(e["return"], 1), e["length"]) for e in finished]
    assert f"over {len(finished)} episode(s)" in out and "interrupted" in out
    assert f"log: {path}" in out
    assert f"interrupted after {len(finished)} of 200 episode(s)" in err
    # The log says so itself (its lisan-run metadata still names the 200 episodes asked for) ...
    assert log.metadata["lisan-run"]["episodes"] == "200"
    mark = log.metadata["interrupted"]
    assert mark["finished_episodes"] == str(len(finished)) and mark["requested_episodes"] == "200"
    assert int(mark["cut_episode"]) == len(finished)
    # ... and lisan-inspect shows it, in words and in --json.
    res = run("lisan-inspect", path, cwd=ex.dir)
    assert f"INTERRUPTED (Ctrl-C) after {len(finished)} of 200 episodes" in res.stdout.splitlines()[0], res.stdout
    s = json.loads(run("lisan-inspect", path, "--json", cwd=ex.dir).stdout)
    assert s["interrupted"]["finished_episodes"] == str(len(finished))
