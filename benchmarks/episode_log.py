"""Closed-loop returns that survive an interruption: every episode's return is appended to a log as it
ends, and a benchmark started again with the same inputs runs only the episodes the log lacks.

The log is JSON lines: a header naming what produced the returns (the benchmark's arguments and the
SHA-256 of every file it reads), then one `{"row", "seed", "return"}` per episode. A last line cut off
by a kill is ignored. A log whose header differs from the run's is refused in one line, so returns of
another actor never mix in.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm


class EpisodeLog:
    """`returns(row)`: the seeds done so far -> their returns; `add(row, seed, ret)` appends one."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.done: dict[str, dict[int, float]] = {}
        if self.path.exists():
            self._read(header)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._append(header)

    def _read(self, header: dict) -> None:
        raw = self.path.read_bytes()
        if not raw.endswith(b"\n"):  # drop the line a kill cut off, so that appends start lines of their own
            raw = raw[:raw.rfind(b"\n") + 1]
            with open(self.path, "r+b") as f:
                f.truncate(len(raw))
        lines = raw.decode("utf-8").splitlines()
        if not lines:  # killed before its header was whole
            self._append(header)
            return
        try:
            found = json.loads(lines[0])
        except json.JSONDecodeError:
            found = None
        if found != json.loads(json.dumps(header)):
            raise SystemExit(f"{self.path} holds the returns of other inputs (another actor, seeds or step cap): "
                             "delete it to start again")
        for line in lines[1:]:
            e = json.loads(line)
            self.done.setdefault(e["row"], {})[int(e["seed"])] = float(e["return"])

    def _append(self, entry: dict) -> None:
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(entry) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def returns(self, row: str) -> dict[int, float]:
        return self.done.setdefault(row, {})

    def add(self, row: str, seed: int, ret: float) -> None:
        self.returns(row)[int(seed)] = float(ret)
        self._append({"row": row, "seed": int(seed), "return": float(ret)})


def logged_returns(log: EpisodeLog | None, row: str, policy: Callable, env_id: str, seeds: list[int],
                   max_steps: int, workers: int = 1) -> np.ndarray:
    """One return per seed, in order: those in the log as they are, the rest run now (with a progress
    bar on stderr; over `workers` forked processes where more than 1) and logged as each episode ends.
    An episode's return depends on its seed only, so the workers change no return."""
    done = log.returns(row) if log is not None else {}
    todo = [s for s in seeds if s not in done]
    with tqdm(total=len(seeds), initial=len(seeds) - len(todo), desc=row, unit="episode", file=sys.stderr,
              leave=False) as bar:
        for seed, ret in _episodes(policy, env_id, todo, max_steps, workers):
            if log is not None:
                log.add(row, seed, ret)
            else:
                done[seed] = ret
            bar.update()
    return np.asarray([done[s] for s in seeds])


_JOB: tuple | None = None  # (policy, env_id, max_steps) of the episodes to run; a forked worker inherits it
_ENVS: dict = {}           # this process's environment per id, made once


def _episodes(policy: Callable, env_id: str, seeds: list[int], max_steps: int, workers: int):
    """(seed, return) of every seed, as each episode ends."""
    global _JOB
    _JOB = (policy, env_id, max_steps)  # a policy (an engine, xylosim's layer) need not pickle: forks copy it
    if workers <= 1 or len(seeds) <= 1:
        yield from map(_episode, seeds)
        return
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(min(workers, len(seeds))) as pool:
        yield from pool.imap_unordered(_episode, seeds)


def _episode(seed: int) -> tuple[int, float]:
    from lisan_deploy.envs import make_env
    from lisan_deploy.rollout import run_episode

    policy, env_id, max_steps = _JOB
    if env_id not in _ENVS:
        _ENVS[env_id] = make_env(env_id)
    return seed, run_episode(policy, _ENVS[env_id], seed, max_steps)[0]
