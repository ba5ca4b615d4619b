"""K independent networks ("members") in one recurrence call: lateral (K, N, N), batch rows split by member.

Each member's spikes, voltages and gradients must be bit-identical (torch.equal) to a separate 2-D call on
its rows with lateral[k], in the Python loops and in the native kernel alike; native against Python is
held to the standard of tests/test_neurons.py (test_native_recurrence_equals_python).
"""

import itertools

import pytest
import torch

from lisan_deploy.training import neurons
from lisan_deploy.training.native import native_recurrence
from lisan_deploy.training.neurons import (NeuronParams, SpikingRecurrence, lateral_mask, recurrence_backward,
                                           recurrence_backward_python, run_dynamics, run_dynamics_python)

A, BETA, VTH, WIN = 0.5, 0.75, 0.5, 0.5

# (reset, dtype, K members, B/K rows per member, N neurons, T timesteps)
CASES = list(itertools.product(["hard", "soft"], ["float32", "float64"], [1, 3], [1, 4], [5, 16], [1, 5]))


def make_inputs(K, M, N, T, dtype, seed):
    g = torch.Generator().manual_seed(seed)
    B = K * M
    ff = (torch.randn(T, B, N, generator=g) * 0.6 + 0.3).to(dtype)
    lat = (torch.randn(K, N, N, generator=g) * 0.3).to(dtype) * lateral_mask(N, "full").to(dtype)
    gs = torch.randn(T, B, N, generator=g).to(dtype)
    return ff, lat, gs


def rows(k, M):
    return slice(k * M, (k + 1) * M)


def assert_members_equal(K, M, batched, per_member):
    """batched: (spikes, volts, grad_ff, grad_lat) of the K-member call; per_member[k]: the same of member k's
    own 2-D call. Bit for bit."""
    s, v, gf, gl = batched
    assert gl.shape == (K,) + per_member[0][3].shape
    for k, (sk, vk, gfk, glk) in enumerate(per_member):
        r = rows(k, M)
        assert torch.equal(s[:, r], sk), f"member {k}: spikes"
        assert torch.equal(v[:, r], vk), f"member {k}: volts"
        assert torch.equal(gf[:, r], gfk), f"member {k}: grad_ff"
        assert torch.equal(gl[k], glk), f"member {k}: grad_lat"


def low_level(forward, backward, ff, lat, gs, p):
    s, v = forward(ff, lat, p)
    gf, gl = backward(gs, s, v, lat, p)
    return s, v, gf, gl


def autograd(ff, lat, gs, p):
    ff = ff.clone().requires_grad_()
    lat = lat.clone().requires_grad_()
    s = SpikingRecurrence.apply(ff, lat, p)
    (s * gs).sum().backward()
    return s.detach(), None, ff.grad, lat.grad


@pytest.mark.parametrize("reset,dtype,K,M,N,T", CASES)
def test_members_bit_exact(reset, dtype, K, M, N, T, monkeypatch):
    seed = CASES.index((reset, dtype, K, M, N, T))
    dtype = getattr(torch, dtype)
    ff, lat, gs = make_inputs(K, M, N, T, dtype, seed=seed)
    p = NeuronParams(A, BETA, VTH, WIN, reset)
    native = native_recurrence()

    def member_inputs(k):
        r = rows(k, M)
        return ff[:, r].contiguous(), lat[k].clone(), gs[:, r].contiguous()

    # Python loops, called directly
    py = low_level(run_dynamics_python, recurrence_backward_python, ff, lat, gs, p)
    py_members = [low_level(run_dynamics_python, recurrence_backward_python, *member_inputs(k), p)
                  for k in range(K)]
    assert_members_equal(K, M, py, py_members)
    if ff.numel() >= 200:
        assert 0.05 < py[0].mean() < 0.95  # the comparison sees both spikes and silence

    # through the dispatchers: native when it builds
    disp = low_level(run_dynamics, recurrence_backward, ff, lat, gs, p)
    disp_members = [low_level(run_dynamics, recurrence_backward, *member_inputs(k), p) for k in range(K)]
    assert_members_equal(K, M, disp, disp_members)

    # autograd through SpikingRecurrence.apply, on the native path (if any), then on the Python path
    for use_python in ([False, True] if native is not None else [True]):
        if use_python:
            monkeypatch.setattr(neurons, "native_recurrence", lambda: None)
        s, _, gf, gl = autograd(ff, lat, gs, p)
        want = py if use_python else disp
        assert torch.equal(s, want[0]) and torch.equal(gf, want[2]) and torch.equal(gl, want[3])
        for k in range(K):
            sk, _, gfk, glk = autograd(*member_inputs(k), p)
            r = rows(k, M)
            assert torch.equal(s[:, r], sk) and torch.equal(gf[:, r], gfk) and torch.equal(gl[k], glk), f"member {k}"
        monkeypatch.undo()

    if native is None:
        return
    # native, batched, against the Python loops batched: as in tests/test_neurons.py
    s_nat, v_nat = native.forward(ff, lat, A, BETA, VTH, reset == "hard")
    s_py, v_py = py[0], py[1]
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(v_nat, v_py, rtol=0, atol=tol)
    assert (s_nat != s_py).float().mean() < 1e-3
    gf_nat, gl_nat = native.backward(gs, s_py, v_py, lat, A, BETA, VTH, WIN, reset == "hard", 0)
    torch.testing.assert_close(gf_nat, py[2], rtol=0, atol=tol)
    torch.testing.assert_close(gl_nat, py[3], rtol=1e-10 if dtype == torch.float64 else 1e-5, atol=tol)


def test_members_without_lateral_are_a_larger_batch():
    ff, _, gs = make_inputs(3, 4, 16, 5, torch.float64, seed=3)
    p = NeuronParams(A, BETA, VTH, WIN, "soft")
    s, v, gf, gl = low_level(run_dynamics, recurrence_backward, ff, None, gs, p)
    assert gl is None
    for k in range(3):
        r = rows(k, 4)
        sk, vk, gfk, _ = low_level(run_dynamics, recurrence_backward, ff[:, r].contiguous(), None,
                                   gs[:, r].contiguous(), p)
        assert torch.equal(s[:, r], sk) and torch.equal(v[:, r], vk) and torch.equal(gf[:, r], gfk)


BAD_LATERALS = [
    (torch.zeros(3, 8, 8), "divisible by K"),  # B = 4 rows, K = 3
    (torch.zeros(2, 8, 7), r"\(K, 8, 8\)"),
    (torch.zeros(2, 7, 8), r"\(K, 8, 8\)"),
    (torch.zeros(8, 7), r"\(8, 8\)"),
    (torch.zeros(0, 8, 8), r"\(K, 8, 8\)"),
    (torch.zeros(1, 2, 8, 8), r"\(K, 8, 8\)"),
]


@pytest.mark.parametrize("lat,match", BAD_LATERALS)
def test_members_bad_shapes_raise(lat, match):
    p = NeuronParams(A, BETA, VTH, WIN, "hard")
    ff = torch.zeros(2, 4, 8)
    v = torch.zeros(2, 4, 8)
    for forward in (run_dynamics_python, run_dynamics):
        with pytest.raises(ValueError, match=match):
            forward(ff, lat, p)
    for backward in (recurrence_backward_python, recurrence_backward):
        with pytest.raises(ValueError, match=match):
            backward(v, v, v, lat, p)
    with pytest.raises(ValueError, match=match):
        SpikingRecurrence.apply(ff, lat, p)
    native = native_recurrence()
    if native is None:
        return
    with pytest.raises(RuntimeError, match=match):
        native.forward(ff, lat, A, BETA, VTH, True)
    with pytest.raises(RuntimeError, match=match):
        native.backward(v, v, v, lat, A, BETA, VTH, WIN, True, 0)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_bits_do_not_depend_on_where_the_lateral_weights_sit(dtype):
    """torch's MKL can round a product differently with an operand's address (on an AMD EPYC, W_N 200 bytes
    into its tensor moved a float32 volt by one ulp). The same W_N at offsets 1..15 elements into a larger
    tensor must give the bits of W_N in its own allocation, in the Python loops and the native kernel."""
    dtype = getattr(torch, dtype)
    native = native_recurrence()
    p = NeuronParams(A, BETA, VTH, WIN, "soft")
    for seed, (M, N) in enumerate([(1, 5), (4, 16), (1, 33)]):
        ff, lat, gs = make_inputs(1, M, N, 5, dtype, seed=100 + seed)
        lat = lat[0].clone()
        forwards = [(run_dynamics_python, recurrence_backward_python)]
        if native is not None:
            forwards.append((run_dynamics, recurrence_backward))
        for forward, backward in forwards:
            want = low_level(forward, backward, ff, lat, gs, p)
            for offset in range(1, 16):
                moved = torch.empty(offset + N * N, dtype=dtype)[offset:].view(N, N)
                moved.copy_(lat)
                got = low_level(forward, backward, ff, moved, gs, p)
                for name, w, g in zip(("spikes", "volts", "grad_ff", "grad_lat"), want, got):
                    assert torch.equal(w, g), f"{forward.__name__}, (M, N) = {(M, N)}, offset {offset}: {name}"
