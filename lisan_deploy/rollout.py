"""One seeded episode of a policy (numpy observation -> numpy action): the loop every evaluation shares."""

from __future__ import annotations

from typing import Callable

import numpy as np


def run_episode(policy: Callable, env, seed: int, max_steps: int,
                on_obs: Callable[[np.ndarray], None] | None = None) -> tuple[float, int]:
    """Return and length of the episode from `env.reset(seed=seed)`, capped at `max_steps`.

    `on_obs` sees every observation the policy acts on.
    """
    obs, _ = env.reset(seed=int(seed))
    total, steps = 0.0, 0
    while steps < max_steps:
        if on_obs is not None:
            on_obs(obs)
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            break
    return total, steps


def episode_returns(policy: Callable, env_id: str, seeds, max_steps: int = 1000,
                    on_episode: Callable[[float, int], None] | None = None) -> np.ndarray:
    """Returns of one episode per seed in a fresh environment; `on_episode(return, length)` after each."""
    from .envs import make_env

    env = make_env(env_id)
    returns = []
    try:
        for s in seeds:
            ret, length = run_episode(policy, env, s, max_steps)
            returns.append(ret)
            if on_episode is not None:
                on_episode(ret, length)
        return np.asarray(returns)
    finally:
        env.close()


def rollout_observations(policy: Callable, env_id: str, episodes: int, seed: int, max_steps: int = 1000) -> np.ndarray:
    """Observations visited by `policy` over episodes with seeds seed, seed+1, ..."""
    from .envs import make_env

    env = make_env(env_id)
    seen: list = []
    try:
        for i in range(episodes):
            run_episode(policy, env, seed + i, max_steps, seen.append)
    finally:
        env.close()
    return np.asarray(seen, dtype=np.float32)
