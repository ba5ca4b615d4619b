"""`lisan-run`'s progress bar counts episodes (short and long alike) and ends full; a --max-steps above the
environment's own episode limit is capped at it, said in one stderr line; without --max-steps the step cap is
the environment's own limit and nothing is said."""

import json
import re

from _lisan_run_common import exported, run, run_all


def last_bar(stderr: str) -> str:
    """The last state tqdm drew (it redraws with carriage returns)."""
    states = [s for s in re.split(r"[\r\n]", stderr) if "|" in s]
    assert states, stderr
    return states[-1]


def test_bar_ends_full_and_max_steps_above_the_limit_is_capped(tmp_path_factory):
    ex = exported(tmp_path_factory)
    cwd = tmp_path_factory.mktemp("progress")
    res = run_all({
        "capped": ("lisan-run", ex.netlist, "--env", "hopper", "--episodes", 2, "--max-steps", 10_000_000,
                   "--no-log"),
        "json": ("lisan-run", ex.netlist, "--env", "hopper", "--episodes", 2, "--max-steps", 10_000_000,
                 "--no-log", "--json"),
    }, cwd=cwd)
    capped, report = res["capped"], res["json"]
    assert capped.returncode == 0 and report.returncode == 0, (capped.stderr, report.stderr)
    episodes = json.loads(report.stdout)["episodes"]
    assert any(e["terminated"] and e["length"] < 1000 for e in episodes), episodes  # an early end to show
    notes = [line for line in capped.stderr.splitlines() if "--max-steps" in line]
    assert notes == ["lisan-run: note: --max-steps 10000000 is above Hopper-v5's own limit of 1000 steps per "
                     "episode: episodes end at 1000"], capped.stderr
    bar = last_bar(capped.stderr)
    assert "2/2" in bar and "100%" in bar and "episode" in bar, bar  # over episodes, and full at the end
    assert "10000000" not in bar and "2000" not in bar, bar


def test_a_cap_below_the_limit_says_nothing_and_fills_the_bar(tmp_path_factory):
    ex = exported(tmp_path_factory)
    res = run("lisan-run", ex.netlist, "--env", "hopper", "--episodes", 3, "--max-steps", 400, "--no-log",
              cwd=tmp_path_factory.mktemp("progress_small"))
    assert res.returncode == 0, res.stderr
    assert "note:" not in res.stderr, res.stderr
    bar = last_bar(res.stderr)
    assert "3/3" in bar and "100%" in bar, bar


def test_the_bar_counts_episodes_with_the_current_step_beside_it():
    from types import SimpleNamespace

    from lisan_deploy.cli.run import Progress
    from lisan_deploy.runtime.deploy import capped_max_steps, env_limit

    class Bar:
        def __init__(self, **kw):
            self.kw, self.n, self.postfix = kw, 0, None

        def update(self, n):
            self.n += n

        def set_postfix_str(self, s):
            self.postfix = s

        def close(self):
            pass

    unlimited = SimpleNamespace(spec=SimpleNamespace(max_episode_steps=None))
    assert env_limit(unlimited) is None and capped_max_steps(unlimited, "X-v0", 10 ** 9) == 10 ** 9
    assert capped_max_steps(unlimited, "X-v0", None) == 1000
    limited = SimpleNamespace(spec=SimpleNamespace(max_episode_steps=200))
    assert capped_max_steps(limited, "Pendulum-v1", None) == 200  # not given: the limit, and no note
    p = Progress(Bar, 3, disable=False, desc="x")
    assert p.bar.kw["total"] == 3 and p.bar.kw["unit"] == "episode"
    p.drawn = -1e9  # the redraw interval has passed
    for _ in range(40):
        p.step()
    assert p.bar.n == 0 and p.bar.postfix == "episode step 20"  # then not again within the redraw interval
    p.episode(40)  # a short episode moves the bar by one episode, as a long one does
    assert p.bar.n == 1 and p.steps == 0
    for _ in range(1000):
        p.step()
    p.episode(1000)
    assert p.bar.n == 2


def test_max_steps_not_given_says_nothing_on_an_environment_with_a_shorter_limit(tmp_path):
    from _lisan_run_common import export_untrained, run

    res = export_untrained(tmp_path, "Pendulum-v1", 3, 1, 2.0, "pendulum")
    assert res.returncode == 0, res.stderr
    res = run("lisan-run", tmp_path / "pendulum.int8.netlist.json", "--no-log", "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "--max-steps" not in res.stderr and "note:" not in res.stderr, res.stderr
    assert [e["length"] for e in json.loads(res.stdout)["episodes"]] == [200]  # Pendulum-v1's own limit
    res = run("lisan-run", tmp_path / "pendulum.int8.netlist.json", "--no-log", "--max-steps", 1000, "--quiet",
              cwd=tmp_path)
    assert res.returncode == 0 and "--max-steps 1000 is above Pendulum-v1's own limit of 200" in res.stderr, res.stderr
