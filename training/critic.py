"""The twin deep critics of TD3: Q(s, a) = MLP(256, relu, 256, relu, linear) on [s, a], two of them.

Both critics are evaluated together with batched matrix products (their weights stacked along a
leading axis of size 2); mathematically they are two independent MLPs with independent initialisation.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class TwinCritic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256), n: int = 2):
        super().__init__()
        sizes = (obs_dim + act_dim, *hidden, 1)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for m, k in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(m)  # nn.Linear's default initialisation, per critic
            self.weights.append(nn.Parameter(torch.empty(n, m, k).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n, 1, k).uniform_(-bound, bound)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor, only_first: bool = False) -> torch.Tensor:
        """Q values of shape (2, B), or (1, B) with `only_first` (the actor's loss uses Q1 alone)."""
        x = torch.cat([obs, act], dim=-1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if only_first:
                w, b = w[:1], b[:1]
            x = torch.baddbmm(b, x.expand(w.shape[0], *x.shape[-2:]) if x.dim() == 2 else x, w)
            if i < last:
                x = torch.relu(x)
        return x.squeeze(-1)
