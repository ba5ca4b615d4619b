"""Population decoder: firing rates of the output population to actions.

For action j with output population O_jk (K neurons, k = 1..K) over T timesteps:

    r_jk = (1/T) sum_t O_jk(t)
    y_j  = tanh(sum_k w_jk r_jk + b_j) * action_limit
"""

from __future__ import annotations

import math

import torch
from torch import nn


class PopulationDecoder(nn.Module):
    def __init__(self, act_dim: int, pop: int, act_limit: float):
        super().__init__()
        bound = 1.0 / math.sqrt(pop)  # the default init of PopSAN's grouped Conv1d decoder
        self.weight = nn.Parameter(torch.empty(act_dim, pop).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(act_dim).uniform_(-bound, bound))
        self.act_dim, self.pop, self.act_limit = act_dim, pop, act_limit

    def rates(self, spikes: torch.Tensor) -> torch.Tensor:
        """(T, B, act_dim * pop) spikes -> (B, act_dim, pop) firing rates."""
        T, B, _ = spikes.shape
        return (spikes.sum(0) / T).view(B, self.act_dim, self.pop)

    def forward(self, spikes: torch.Tensor) -> torch.Tensor:
        pre = (self.rates(spikes) * self.weight).sum(-1) + self.bias
        return torch.tanh(pre) * self.act_limit
