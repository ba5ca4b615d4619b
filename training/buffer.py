"""Replay buffer: a ring of float32 arrays, sampled uniformly with a seeded numpy generator.

Its whole state (arrays, position, size) is plain tensors so that it travels in a resume checkpoint
loaded with `torch.load(..., weights_only=True)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class Batch:
    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor


class ReplayBuffer:
    FIELDS = ("obs", "act", "rew", "next_obs", "terminated")

    def __init__(self, obs_dim: int, act_dim: int, capacity: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.act = np.zeros((capacity, act_dim), np.float32)
        self.rew = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    def add(self, obs, act, rew: float, next_obs, terminated: bool) -> None:
        i = self.pos
        self.obs[i], self.act[i], self.rew[i] = obs, act, rew
        self.next_obs[i], self.terminated[i] = next_obs, float(terminated)
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(*(torch.from_numpy(getattr(self, f)[idx]) for f in self.FIELDS))

    def recent_obs(self, n: int) -> np.ndarray:
        """The last min(n, size) stored observations, oldest first."""
        n = min(n, self.size)
        return self.obs[(self.pos - n + np.arange(n)) % self.capacity]

    def state_dict(self) -> dict:
        n = self.size  # only the filled part travels
        state = {f: torch.from_numpy(getattr(self, f)[:n].copy()) for f in self.FIELDS}
        state.update(pos=self.pos, size=self.size, capacity=self.capacity)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a saved buffer into one of at least its size (fine-tuning may give a larger capacity)."""
        if state["size"] > self.capacity:
            raise ValueError(f"replay buffer of {state['size']} transitions does not fit capacity {self.capacity}")
        n = state["size"]
        for f in self.FIELDS:
            getattr(self, f)[:n] = state[f].numpy()
        self.pos, self.size = state["pos"], n
