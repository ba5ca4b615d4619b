"""Shared test setup: one torch thread (the test machine is small and shared), and the fixture
hopper_obs (a Hopper-v5 rollout) of the export tests.

torch is optional here: the deployment side (lisan_deploy/, runtime/) is tested without it.
"""

import signal

import numpy as np
import pytest

try:
    import torch
except ImportError:  # pragma: no cover - a numpy-only environment
    torch = None

if torch is not None:
    torch.set_num_threads(1)

# A suite started in the background by a non-interactive shell (`make test &`, `nohup ... &`) inherits SIGINT
# ignored, and so would every tool the tests start: the Ctrl-C tests would send a signal nobody hears. A
# Python handler here is reset to the default at each child's exec, where Python installs its own.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True)
def _one_thread():
    # Trainer(threads=...) changes the process-wide thread count; put every test back on one thread.
    if torch is not None:
        torch.set_num_threads(1)
    yield


def pytest_collection_modifyitems(config, items):
    """Tests marked slow run first, in their collected order. Under pytest-xdist a worker takes tests in this
    order, so the long ones start while the short ones fill the other workers, instead of one of them coming
    last and running alone on a machine whose other cores are idle. (No slow test uses a module fixture: moving
    them splits no module's fixture.)"""
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        rest = [item for item in items if not item.get_closest_marker("slow")]
        items[:] = slow + rest


@pytest.fixture(scope="module")
def hopper_obs():
    """Observations of a short seeded Hopper-v5 rollout with random actions (episodes restart on termination)."""
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    seen = []
    for i in range(300):
        seen.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset(seed=i + 1)
    env.close()
    return np.asarray(seen, np.float32)
