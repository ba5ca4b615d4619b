"""Denormal floats flushed to zero in training's updates.

Why: Adam's moments of a weight whose gradient is zero decay geometrically (m <- 0.9 m, v <- 0.999 v)
and then spend thousands of updates below float32's smallest normal number (2^-126), where x86
arithmetic on them is one to two orders of magnitude slower. A spiking actor whose neurons are silent
or saturated has many such weights: in the Hopper popsan run at 220k steps, 98 % of the actor's
Adam moments (and 40 % of the critics') were denormal, and its TD3 update took 10.1 ms with IEEE
denormals against 6.4 ms flushed (benchmarks/bench_denormals.py, benchmarks/results/). Flushing changes
no number at or above 2^-126: a denormal input reads as zero (DAZ) and a denormal result is written as
zero (FTZ).

The mode (x86 MXCSR, `torch.set_flush_denormal`) belongs to a thread. `flushed_denormals` sets it on
the calling thread for the updates only, so that MuJoCo, numpy and the evaluations between them keep
IEEE arithmetic. torch's intra-op worker threads copy the mode of the thread that starts them, at
their start: `start_workers_flushed` starts them under the flush. In a process whose workers already
run (it ran a parallel torch operation before) they keep their mode; only the speed depends on it.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch

# The smallest positive float32 (2^-149), a denormal; as a bit pattern, so no conversion flushes it.
_SMALLEST_DENORMAL = torch.tensor([1], dtype=torch.int32).view(torch.float32)
# Elements per worker for a parallel warm-up (above ATen's grain size of 32,768).
_GRAIN = 1 << 16


def flushing() -> bool:
    """Whether the calling thread flushes denormals (a denormal times one comes back as zero)."""
    return int(_SMALLEST_DENORMAL.mul(1.0).view(torch.int32)) == 0


@contextmanager
def flushed_denormals() -> Iterator[None]:
    """Denormals flushed to zero on the calling thread inside the block; its mode before restored after."""
    before = flushing()
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(before)


def start_workers_flushed() -> None:
    """Start torch's intra-op worker threads (all of torch.get_num_threads()) under the flush."""
    with flushed_denormals():
        torch.ones(torch.get_num_threads() * _GRAIN).add_(1.0)
