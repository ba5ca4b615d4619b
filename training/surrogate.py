"""The spike non-linearity with its rectangular surrogate gradient (LISAN eq. 9)."""

from __future__ import annotations

import torch


def spike(v: torch.Tensor, threshold: float) -> torch.Tensor:
    """O = [v > threshold] as a float tensor (no gradient)."""
    # Comparisons written straight into a float tensor: on CPU a bool result and its cast cost ~5x more.
    return torch.gt(v, threshold, out=torch.empty_like(v))


def surrogate(v: torch.Tensor, threshold: float, window: float) -> torch.Tensor:
    """dO/dv ~ 1 where |v - threshold| < window, else 0 (a rectangle of height 1, as in PopSAN's code)."""
    return torch.lt((v - threshold).abs_(), window, out=torch.empty_like(v))


class SpikeFunction(torch.autograd.Function):
    """Forward: O = [v > Vth]. Backward: dL/dv = dL/dO * [|v - Vth| < window]."""

    @staticmethod
    def forward(ctx, v: torch.Tensor, threshold: float, window: float) -> torch.Tensor:
        ctx.save_for_backward(v)
        ctx.threshold, ctx.window = threshold, window
        return spike(v, threshold)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (v,) = ctx.saved_tensors
        return grad_out * surrogate(v, ctx.threshold, ctx.window), None, None


class ThresholdST(torch.autograd.Function):
    """Forward: E = [u > theta]. Backward: dL/du = dL/dE (straight through; PopSAN's deterministic encoder)."""

    @staticmethod
    def forward(ctx, u: torch.Tensor, threshold: float) -> torch.Tensor:
        return spike(u, threshold)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        return grad_out, None


class BernoulliST(torch.autograd.Function):
    """Forward: E ~ Bernoulli(p). Backward: dL/dp = dL/dE (straight through; PopSAN's Poisson encoder)."""

    @staticmethod
    def forward(ctx, p: torch.Tensor) -> torch.Tensor:
        return torch.bernoulli(p)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        return grad_out
