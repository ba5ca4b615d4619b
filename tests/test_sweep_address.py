"""`lisan-sweep --address`: an address that cannot work is refused in one line, within seconds, and leaves
no sweep folder behind."""

import socket

import pytest

from _lisan_run_common import assert_one_line_error, run

GRID = ("--env", "Pendulum-v1", "--preset", "dan", "--seeds", "0", "--set", "steps=200")


@pytest.fixture
def closed_port():
    """A local port bound but not listening: a connection to it is refused at once."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


def test_a_ray_client_address_without_ray_client_is_one_line_and_writes_nothing(tmp_path, closed_port):
    pytest.importorskip("ray")
    try:
        import grpc  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("Ray Client is installed here")
    res = run("lisan-sweep", tmp_path / "sw", *GRID, "--address", f"ray://127.0.0.1:{closed_port}", cwd=tmp_path,
              timeout=30)
    assert_one_line_error(res, "lisan-sweep", f"--address ray://127.0.0.1:{closed_port}", "ray[client]")
    assert res.returncode == 2
    assert not (tmp_path / "sw").exists()


def test_an_address_where_nothing_listens_fails_at_once_and_writes_nothing(tmp_path, closed_port):
    pytest.importorskip("ray")
    res = run("lisan-sweep", tmp_path / "sw", *GRID, "--address", f"127.0.0.1:{closed_port}", cwd=tmp_path,
              timeout=20)
    assert_one_line_error(res, "lisan-sweep", f"--address 127.0.0.1:{closed_port}", "cannot connect")
    assert res.returncode == 2
    assert not (tmp_path / "sw").exists()


def test_a_malformed_address_is_refused(tmp_path):
    res = run("lisan-sweep", tmp_path / "sw", *GRID, "--address", "nonsense", cwd=tmp_path, timeout=20)
    assert_one_line_error(res, "lisan-sweep", "write host:port")
    assert not (tmp_path / "sw").exists()
