"""A closed-loop benchmark killed part-way loses no episode: started again with the same inputs it runs
only the episodes its log lacks, and its returns equal those of a run never interrupted."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import episode_log
from episode_log import EpisodeLog, logged_returns
from lisan_deploy.rollout import episode_returns

ROOT = Path(__file__).resolve().parents[1]
ENV, STEPS, SEEDS = "Pendulum-v1", 15, [3, 4, 5, 6]
HEADER = {"benchmark": "test", "args": {"episodes": 4}}


class Policy:
    """A deterministic policy that counts its calls and can be killed at the n-th."""

    def __init__(self, kill_at: int | None = None):
        self.calls, self.kill_at = 0, kill_at

    def __call__(self, obs):
        self.calls += 1
        if self.calls == self.kill_at:
            raise KeyboardInterrupt
        return np.array([np.clip(-2.0 * obs[2], -2.0, 2.0)], np.float32)


def test_a_killed_run_resumes_with_only_the_missing_episodes(tmp_path):
    path = tmp_path / "out.json.episodes.jsonl"
    with pytest.raises(KeyboardInterrupt):  # killed in the third episode
        logged_returns(EpisodeLog(path, HEADER), "row", Policy(kill_at=2 * STEPS + 5), ENV, SEEDS, STEPS)
    assert len(path.read_text().splitlines()) == 1 + 2  # the header and two episodes
    again = Policy()
    resumed = logged_returns(EpisodeLog(path, HEADER), "row", again, ENV, SEEDS, STEPS)
    assert again.calls == 2 * STEPS  # only the last two episodes ran
    np.testing.assert_array_equal(resumed, episode_returns(Policy(), ENV, SEEDS, STEPS))
    untouched = Policy()
    assert np.array_equal(logged_returns(EpisodeLog(path, HEADER), "row", untouched, ENV, SEEDS, STEPS), resumed)
    assert untouched.calls == 0


def test_workers_change_no_return(tmp_path):
    log = EpisodeLog(tmp_path / "log.jsonl", HEADER)
    parallel = logged_returns(log, "row", Policy(), ENV, SEEDS, STEPS, workers=2)
    np.testing.assert_array_equal(parallel, episode_returns(Policy(), ENV, SEEDS, STEPS))
    assert sorted(EpisodeLog(tmp_path / "log.jsonl", HEADER).returns("row")) == SEEDS  # every one logged


def test_a_line_cut_off_by_a_kill_is_dropped(tmp_path):
    path = tmp_path / "log.jsonl"
    log = EpisodeLog(path, HEADER)
    log.add("row", 3, -12.5)
    with open(path, "a") as f:
        f.write('{"row": "row", "seed": 4, "ret')  # the kill came mid-line
    log = EpisodeLog(path, HEADER)
    assert log.returns("row") == {3: -12.5}
    log.add("row", 4, -7.0)
    assert [json.loads(line) for line in path.read_text().splitlines()][1:] == [
        {"row": "row", "seed": 3, "return": -12.5}, {"row": "row", "seed": 4, "return": -7.0}]


def test_a_log_of_other_inputs_is_refused(tmp_path):
    path = tmp_path / "log.jsonl"
    EpisodeLog(path, HEADER).add("row", 3, 1.0)
    with pytest.raises(SystemExit, match="returns of other inputs"):
        EpisodeLog(path, {"benchmark": "test", "args": {"episodes": 5}})


def test_fidelity_started_again_reads_every_return_from_its_log(tmp_path, monkeypatch):
    import fidelity

    out = tmp_path / "fidelity.json"
    argv = ["--checkpoint", str(ROOT / "examples/hopper-lisan/actor.pt"), "--bits", "8", "--episodes", "2",
            "--max-steps", "10", "--json", str(out)]
    assert fidelity.main(argv) == 0
    first = json.loads(out.read_text())
    assert len(first["rows"]) == 1 and len(first["float_returns"]) == 2

    asked = []

    def only_logged(policy, env_id, seeds, *rest):  # every row asks for its missing episodes: none
        asked.append(list(seeds))
        return real(policy, env_id, seeds, *rest)

    real = episode_log._episodes
    monkeypatch.setattr(episode_log, "_episodes", only_logged)
    out.unlink()
    assert fidelity.main(argv) == 0
    again = json.loads(out.read_text())
    assert again["float_returns"] == first["float_returns"]
    assert again["rows"][0]["returns"] == first["rows"][0]["returns"]
    assert asked == [[], []]  # the float row and the 8-bit row, each with nothing left to run
