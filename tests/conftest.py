"""Shared test setup: one torch thread (the test machine is small and shared).

torch is optional here: the deployment side (lisan_deploy/, runtime/) is tested without it.
"""

import pytest

try:
    import torch
except ImportError:  # pragma: no cover - a numpy-only environment
    torch = None

if torch is not None:
    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_thread():
    # Trainer(threads=...) changes the process-wide thread count; put every test back on one thread.
    if torch is not None:
        torch.set_num_threads(1)
    yield
