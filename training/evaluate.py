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


@dataclass(frozen=True)
class OutputHealth:
    """How much of a spiking actor's output population still carries the state, over n observations.

    `never` / `always`: shares of output neurons that never fire / fire at every timestep; `constant`:
    the share whose spike count is the same for every observation (silent and saturated ones included);
    `dead_actions`: action dimensions whose every neuron is constant, so the actor gives that dimension
    one value whatever the state (a joint that never moves). A constant neuron, once its voltage is far
    from threshold, passes no rectangular surrogate gradient either, so a dead action rarely comes back.
    """

    never: float
    always: float
    constant: float
    dead_actions: int

    @property
    def dead(self) -> bool:
        """Whether any action dimension is dead: one value of it for every state."""
        return self.dead_actions > 0


@torch.no_grad()
def output_saturation(actor: torch.nn.Module, obs: np.ndarray) -> OutputHealth | None:
    """The OutputHealth of `actor` on `obs` (raw observations, shape (n, obs_dim)); None for a
    non-spiking actor or no observations. Random generators are left as they were (a Poisson encoder
    draws here)."""
    if not hasattr(actor, "trace") or len(obs) == 0:
        return None
    with torch.random.fork_rng():
        spikes = actor.trace(torch.as_tensor(obs, dtype=torch.float32))["spikes"][-1]  # (T, n, N)
    return population_shares(spikes, actor.config.act_dim)


def population_shares(spikes: torch.Tensor, act_dim: int) -> OutputHealth:
    """The OutputHealth of an output layer's (T, n, N) spikes over n inputs, its N neurons `act_dim`
    contiguous populations (the decoder's layout)."""
    rate = spikes.mean(dim=(0, 1))
    counts = spikes.sum(0)
    constant = (counts == counts[:1]).all(0)
    dead_actions = int(constant.view(act_dim, -1).all(1).sum())
    return OutputHealth(float((rate == 0).double().mean()), float((rate == 1).double().mean()),
                        float(constant.double().mean()), dead_actions)
