"""`lisan-run`'s progress bar ends full when episodes terminate early; a --max-steps above the environment's
own episode limit is capped at it, said in one stderr line; an environment without a limit gets a bar over
episodes (a step cap it never reaches would give an absurd ETA)."""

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
    assert "2000/2000" in bar and "100%" in bar, bar  # over min(max_steps, limit), and full at the end
    assert "10000000" not in bar and "20000000" not in bar, bar


def test_a_cap_below_the_limit_says_nothing_and_fills_the_bar(tmp_path_factory):
    ex = exported(tmp_path_factory)
    res = run("lisan-run", ex.netlist, "--env", "hopper", "--episodes", 3, "--max-steps", 400, "--no-log",
              cwd=tmp_path_factory.mktemp("progress_small"))
    assert res.returncode == 0, res.stderr
    assert "note:" not in res.stderr, res.stderr
    bar = last_bar(res.stderr)
    assert "1200/1200" in bar and "100%" in bar, bar


def test_without_an_episode_limit_the_bar_counts_episodes():
    from types import SimpleNamespace

    from lisan_deploy.runtime.cli import Progress, capped_max_steps, env_limit

    class Bar:
        def __init__(self, **kw):
            self.kw, self.n = kw, 0

        def update(self, n):
            self.n += n

        def close(self):
            pass

    unlimited = SimpleNamespace(spec=SimpleNamespace(max_episode_steps=None))
    assert env_limit(unlimited) is None and capped_max_steps(unlimited, "X-v0", 10 ** 9) == 10 ** 9
    p = Progress(Bar, 3, None, disable=False, desc="x")
    assert p.bar.kw["total"] == 3 and p.bar.kw["unit"] == "episode"
    for _ in range(17):
        p.step()
    p.episode(17)
    assert p.bar.n == 1
    q = Progress(Bar, 2, 100, disable=False, desc="x")
    for _ in range(30):
        q.step()
    q.episode(30)  # terminated at step 30 of 100: the bar moves to the episode's end
    assert q.bar.n == 100 and q.bar.kw["total"] == 200
