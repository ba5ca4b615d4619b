"""Running observation normalisation, part of the actor so that it travels in every checkpoint.

    x_norm = clip((x - mean) / sqrt(var + eps), -clip, clip),   eps = float32 machine epsilon

mean and var are running statistics over every observation seen in training (parallel Welford update).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from lisan_deploy.config import OBS_NORM_EPS as EPS


class RunningNorm(nn.Module):
    def __init__(self, dim: int, clip: float = 3.0, enabled: bool = True):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.clip, self.enabled = clip, enabled

    @torch.no_grad()
    def update(self, x: np.ndarray | torch.Tensor) -> None:
        x = torch.as_tensor(np.asarray(x, dtype=np.float64)).reshape(-1, self.mean.shape[0])
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        if self.count == 0:
            self.mean.copy_(batch_mean)
            self.var.copy_(batch_var)
            self.count.fill_(n)
            return
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total
        self.mean += delta * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        std = torch.sqrt(self.var + EPS).to(x.dtype)
        return torch.clamp((x - self.mean.to(x.dtype)) / std, -self.clip, self.clip)
