"""Shared test setup: one torch thread (the test machine is small and shared).

torch is optional here: the deployment side (lisan_deploy/, runtime/) is tested without it.
"""

import signal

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
