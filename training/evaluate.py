"""Evaluation as in the paper: the mean return of deterministic episodes (no exploration noise).

Episode i of an evaluation starts from `env.reset(seed=seed + i)`, so every evaluation of a run sees
the same initial states and none of them overlaps the training environment's seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lisan_deploy.rollout import run_episode


@dataclass
class EvalResult:
    returns: np.ndarray
    lengths: np.ndarray

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())


def torch_policy(actor: torch.nn.Module):
    """Wrap an actor as numpy obs -> numpy action at batch 1."""
    @torch.no_grad()
    def act(obs: np.ndarray) -> np.ndarray:
        return actor(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
    return act


def evaluate(actor: torch.nn.Module, env, episodes: int, seed: int, max_steps: int = 1000) -> EvalResult:
    return evaluate_policy(torch_policy(actor), env, episodes, seed, max_steps)


def evaluate_policy(policy, env, episodes: int, seed: int, max_steps: int = 1000) -> EvalResult:
    """Episodes of a numpy policy (obs -> action), such as the integer engine's `act`."""
    results = [run_episode(policy, env, seed + i, max_steps) for i in range(episodes)]
    return EvalResult(np.array([r for r, _ in results]), np.array([n for _, n in results]))


DEAD_SAMPLE = 1000  # the most recent stored observations the output population is judged on


@torch.no_grad()
def output_saturation(actor: torch.nn.Module, obs: np.ndarray) -> tuple[float, float, float] | None:
    """Fractions of output neurons that never fire, that fire at every timestep, and whose spike count
    is the same for every one of `obs` (raw observations, shape (n, obs_dim)). Each kind carries no
    state and, once its voltage is far from threshold, passes no rectangular surrogate gradient: a
    population whose every neuron is constant gives one action for every state, and is dead. None for a
    non-spiking actor or no observations. Random generators are left as they were (a Poisson encoder
    draws here)."""
    if not hasattr(actor, "trace") or len(obs) == 0:
        return None
    with torch.random.fork_rng():
        spikes = actor.trace(torch.as_tensor(obs, dtype=torch.float32))["spikes"][-1]  # (T, n, N)
    return population_shares(spikes)


def population_shares(spikes: torch.Tensor) -> tuple[float, float, float]:
    """Of a layer's (T, n, N) spikes over n inputs: the shares of its N neurons that never fire, that fire
    at every timestep, and whose spike count is the same for every input."""
    rate = spikes.mean(dim=(0, 1))
    counts = spikes.sum(0)
    constant = (counts == counts[:1]).all(0)
    return float((rate == 0).double().mean()), float((rate == 1).double().mean()), float(constant.double().mean())
