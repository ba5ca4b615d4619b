"""Golden traces of the integer LIF neuron (IntegerLIF.run with record=True), computed by hand.

Every expected integer below was worked out on paper from the equations in
lisan_deploy/fixedpoint/lif.py (c(t) = sat(trunc(c D_a / 4096) + ff), v(t) = sat(r(t) + c(t) + lateral),
o(t) = [v > THETA]); the comments show the arithmetic. Truncation is toward zero: -7 * 2048 / 4096 = -3.5 -> -3.
"""

import numpy as np
import pytest

from lisan_deploy.fixedpoint import STATE_MAX, IntegerLIF

S = STATE_MAX  # 2^19 - 1 = 524287


def make_layer(weights, bias, threshold, da=2048, db=2048, reset="hard", **kw):
    w = np.asarray(weights, np.int8)
    n = w.shape[0]
    return IntegerLIF(name="t", weights=w, bias=np.asarray(bias, np.int32), threshold=np.asarray(threshold, np.int32),
                      current_decay=da, voltage_decay=db, reset=reset, scale=np.ones(n, np.float32), **kw)


def run(layer, x):
    """x: (T, M) single-sample input -> spikes, volts, currents as (N, T) int arrays (one row per neuron)."""
    x = np.asarray(x, np.float32)[:, None, :]
    s, v, c = layer.run(x, record=True)
    assert s.shape == v.shape == c.shape == (x.shape[0], 1, layer.size)
    assert v.dtype == np.int32 and c.dtype == np.int32
    assert set(np.unique(s)) <= {0.0, 1.0}
    return s[:, 0].T.astype(int), v[:, 0].T, c[:, 0].T


def check(layer, x, spikes, volts, currents):
    s, v, c = run(layer, x)
    np.testing.assert_array_equal(c, np.array(currents), err_msg="currents")
    np.testing.assert_array_equal(v, np.array(volts), err_msg="volts")
    np.testing.assert_array_equal(s, np.array(spikes), err_msg="spikes")
    # the run without record gives the same spikes
    s2 = layer.run(np.asarray(x, np.float32)[:, None, :])
    np.testing.assert_array_equal(s2[:, 0].T, np.array(spikes))


def test_hard_reset_half_decays_with_negative_truncation():
    layer = make_layer([[10, -3], [5, 5], [-7, -1]], bias=[0, -2, 0], threshold=[12, 100, 5])
    x = [[1, 0], [1, 1], [0, 1], [1, 1]]
    # neuron 0: ff = 10, 7, -3, 7
    #   t1 c=10 v=10 | t2 c=5+7=12 v=5+12=17 spike | t3 c=6-3=3 v=trunc(17/2)=8 -> reset 0, +3 = 3 | t4 c=1+7=8 v=1+8=9
    # neuron 1: ff = 3, 8, 3, 8 (bias -2); threshold 100 never reached
    #   t1 c=3 v=3 | t2 c=1+8=9 v=1+9=10 | t3 c=4+3=7 v=5+7=12 | t4 c=3+8=11 v=6+11=17
    # neuron 2: ff = -7, -8, -1, -8
    #   t1 c=-7 v=-7 | t2 c=trunc(-3.5)=-3 -8 = -11, v=-3-11=-14 | t3 c=trunc(-5.5)=-5 -1 = -6, v=-7-6=-13
    #   t4 c=-3-8=-11, v=trunc(-6.5)=-6 -11 = -17   (floor division would give -4, -6, -7: not what we want)
    check(layer, x,
          spikes=[[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]],
          volts=[[10, 17, 3, 9], [3, 10, 12, 17], [-7, -14, -13, -17]],
          currents=[[10, 12, 3, 8], [3, 9, 7, 11], [-7, -11, -6, -11]])


def test_decays_3072():
    layer = make_layer([[9], [-9]], bias=[0, 0], threshold=[25, 25], da=3072, db=3072)
    x = [[1], [1], [0], [0]]
    # retention 0.75: trunc(0.75 x)
    # n0: t1 c=9 v=9 | t2 c=trunc(6.75)=6+9=15, v=6+15=21 | t3 c=trunc(11.25)=11, v=trunc(15.75)=15+11=26 > 25 spike
    #     t4 c=trunc(8.25)=8, v=trunc(19.5)=19 -> hard reset 0, +8 = 8
    # n1: mirror image, truncation toward zero: -6, -11, -15, -8, -19; never spikes
    check(layer, x,
          spikes=[[0, 0, 1, 0], [0, 0, 0, 0]],
          volts=[[9, 21, 26, 8], [-9, -21, -26, -27]],
          currents=[[9, 15, 11, 8], [-9, -15, -11, -8]])


def test_mixed_decays_2048_current_3072_voltage():
    layer = make_layer([[8]], bias=[0], threshold=[1000], da=2048, db=3072)
    x = [[1], [1], [1], [1]]
    # c: 8, 4+8=12, 6+8=14, 7+8=15
    # v: 8, trunc(6)=6+12=18, trunc(13.5)=13+14=27, trunc(20.25)=20+15=35
    check(layer, x, spikes=[[0, 0, 0, 0]], volts=[[8, 18, 27, 35]], currents=[[8, 12, 14, 15]])


def test_soft_reset_with_reset_decrement():
    layer = make_layer([[20], [6], [12]], bias=[0, 0, -4], threshold=[15, 4, 5], reset="soft",
                       reset_decrement=np.array([8, 2, 9], np.int32))
    x = [[1], [0], [0], [1]]
    # soft: v(t) = trunc(v(t-1) / 2) - R o(t-1) + c(t)
    # n0 (R=8): t1 c=20 v=20 spike | t2 c=10, v=10-8+10=12 | t3 c=5, v=6+5=11 | t4 c=2+20=22, v=5+22=27 spike
    # n1 (R=2): t1 c=6 v=6 spike | t2 c=3, v=3-2+3=4 (not > 4) | t3 c=1, v=2+1=3 | t4 c=0+6=6, v=1+6=7 spike
    # n2 (R=9, bias -4): ff = 8, -4, -4, 8
    #   t1 c=8 v=8 spike | t2 c=4-4=0, v=4-9+0=-5 | t3 c=0-4=-4, v=trunc(-2.5)=-2-4=-6
    #   t4 c=-2+8=6, v=-3+6=3
    check(layer, x,
          spikes=[[1, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 0]],
          volts=[[20, 12, 11, 27], [6, 4, 3, 7], [8, -5, -6, 3]],
          currents=[[20, 10, 5, 22], [6, 3, 1, 6], [8, 0, -4, 6]])


def test_soft_reset_needs_a_decrement():
    with pytest.raises(ValueError, match="reset_decrement"):
        make_layer([[1]], [0], [1], reset="soft")


def test_lateral_full():
    lat = np.array([[0, 0, 0], [15, 0, 0], [-6, 4, 0]], np.int8)  # lat[i, j]: neuron j feeds neuron i
    layer = make_layer([[20], [0], [0]], bias=[0, 0, 0], threshold=[10, 10, 10],
                       lateral_topology="full", lateral_weights=lat)
    x = [[1], [1], [0], [0]]
    # n0: c = 20, 10+20=30, 15+0=15, 7+0=7
    #     v: 20 spike | trunc(20/2)=10 -> reset 0, +30 = 30 spike | 15 -> reset 0, +15 = 15 spike
    #        | trunc(15/2)=7 -> reset 0, +7 = 7, no spike
    # n1: v: 0 | 0 + 15 o0(t1) = 15 spike | 7 -> reset 0, + 15 o0(t2) = 15 spike | 0 + 15 o0(t3) = 15 spike
    # n2: v: 0 | 0 - 6 o0(t1) + 4 o1(t1) = -6 | trunc(-3) = -3, -6 + 4 = -5 | trunc(-2.5) = -2, -6 + 4 = -4
    check(layer, x,
          spikes=[[1, 1, 1, 0], [0, 1, 1, 1], [0, 0, 0, 0]],
          volts=[[20, 30, 15, 7], [0, 15, 15, 15], [0, -6, -5, -4]],
          currents=[[20, 30, 15, 7], [0, 0, 0, 0], [0, 0, 0, 0]])


def band_weights(n=5, left=12, right=3):
    lat = np.zeros((n, n), np.int8)
    for i in range(n):
        lat[i, (i - 1) % n] = left   # from the neighbour before on the ring
        lat[i, (i + 1) % n] = right  # from the neighbour after
    return lat


def test_lateral_band_ring_of_five():
    layer = make_layer([[20], [0], [0], [0], [0]], bias=[0] * 5, threshold=[10] * 5,
                       lateral_topology="band", lateral_k=2, lateral_weights=band_weights())
    x = [[1], [0], [0], [0]]
    # k = 2: each neuron hears only its two ring neighbours (i-1 with weight 12, i+1 with weight 3).
    # t1: n0 c=20 v=20 spike.
    # t2: n0 c=10, v=10 -> reset 0 + 10 = 10 (not > 10); n1 = 12 o0 = 12 spike; n4 = 3 o0 = 3.
    # t3: n0 c=5, v=trunc(10/2)=5 + 3 o1 + 12 o4(0) + 5 = 13 spike; n1 6 -> reset 0; n2 = 12 o1 = 12 spike;
    #     n3 = 0; n4 = trunc(3/2) = 1.
    # t4: n0 c=2, v=6 -> reset 0 + 2 = 2; n1 = 0 + 12 o0 + 3 o2 = 15 spike; n2 6 -> reset 0;
    #     n3 = 12 o2 = 12 spike; n4 = trunc(1/2) = 0 + 3 o0 = 3.
    check(layer, x,
          spikes=[[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]],
          volts=[[20, 10, 13, 2], [0, 12, 0, 15], [0, 0, 12, 0], [0, 0, 0, 12], [0, 3, 1, 3]],
          currents=[[20, 10, 5, 2]] + [[0, 0, 0, 0]] * 4)


def test_lateral_band_rejects_weights_outside_the_ring():
    lat = band_weights()
    lat[0, 2] = 1  # ring distance 2 > k/2 = 1
    with pytest.raises(ValueError, match="outside the topology"):
        make_layer([[1]] * 5, [0] * 5, [1] * 5, lateral_topology="band", lateral_k=2, lateral_weights=lat)
    full = np.ones((3, 3), np.int8)  # a self connection under `full`
    with pytest.raises(ValueError, match="outside the topology"):
        make_layer([[1]] * 3, [0] * 3, [1] * 3, lateral_topology="full", lateral_weights=full)


def test_weight_shift_scales_synapses_not_bias():
    lat = np.array([[0, 0], [2, 0]], np.int8)  # n0 feeds n1 with mantissa 2 -> 2 * 2^2 = 8 state units
    layer = make_layer([[3, -1], [1, 1]], bias=[1, 0], threshold=[20, 1000], weight_shift=2,
                       lateral_topology="full", lateral_weights=lat)
    x = [[1, 1], [1, 0], [0, 0], [1, 1]]
    # ff = (W x) 4 + b: n0 = 9, 13, 1, 9; n1 = 8, 4, 0, 8
    # n0: c 9 | 4+13=17 | 8+1=9 | 4+9=13;  v 9 | 4+17=21 spike | 10 -> reset 0 + 9 = 9 | 4+13 = 17
    # n1: c 8 | 4+4=8 | 4+0=4 | 2+8=10;    v 8 | 4+0+8=12 | 6 + 8 o0(t2) + 4 = 18 | 9 + 0 + 10 = 19
    check(layer, x,
          spikes=[[0, 1, 0, 0], [0, 0, 0, 0]],
          volts=[[9, 21, 9, 17], [8, 12, 18, 19]],
          currents=[[9, 17, 9, 13], [8, 8, 4, 10]])


def test_graded_input_shift_truncates_toward_zero():
    layer = make_layer([[-5, 7], [5, 7]], bias=[0, 3], threshold=[100, 100], input_shift=12)
    a = np.array([[3000, 1000]], np.float32)
    x = np.broadcast_to(a, (4, 1, 2))  # the `pop` coding's time-constant input (stride 0)
    ff = layer.feedforward(x)
    # n0: (-15000 + 7000) / 4096 = -1.95 -> -1 (toward zero); n1: 22000 / 4096 = 5.37 -> 5, + bias 3 = 8
    np.testing.assert_array_equal(ff[:, 0], [[-1, 8]] * 4)
    np.testing.assert_array_equal(layer.feedforward(np.ascontiguousarray(x)), ff)
    s, v, c = layer.run(x, record=True)
    # n0: c = -1, trunc(-0.5)=0 - 1 = -1, ... ; v = -1, 0 - 1 = -1, ...
    # n1: c = 8, 4+8=12, 6+8=14, 7+8=15; v = 8, 4+12=16, 8+14=22, 11+15=26
    np.testing.assert_array_equal(c[:, 0].T, [[-1, -1, -1, -1], [8, 12, 14, 15]])
    np.testing.assert_array_equal(v[:, 0].T, [[-1, -1, -1, -1], [8, 16, 22, 26]])


def test_current_and_voltage_saturate():
    # weight exponent 12: ff = +-381 * 4096 = +-1560576 > 2^19 - 1, so the current saturates at once
    layer = make_layer([[127, 127, 127], [-127, -127, -127]], bias=[0, 0], threshold=[S, S],
                       da=4096, db=4096, weight_shift=12)
    assert layer.saturation_reachable(4) == (True, True)
    x = np.ones((4, 3))
    # t1: c = sat(1560576) = S, v = S.  t2..: c = sat(S + 1560576) = S, v = sat(S + S) = S (never > S: no spike)
    check(layer, x, spikes=[[0] * 4, [0] * 4], volts=[[S] * 4, [-S] * 4], currents=[[S] * 4, [-S] * 4])


def test_voltage_saturates_before_current():
    # ff = +-128 * 2^11 = +-262144: the current stays below 2^19 (its bound 262144 * 1.875 = 491520),
    # the voltage goes over (bound 491520 * 1.875 = 921600).
    layer = make_layer([[64, 64, 0], [-64, -64, 0]], bias=[0, 0], threshold=[S, S], weight_shift=11)
    assert layer.saturation_reachable(4) == (False, True)
    x = np.ones((4, 3))
    # c: 262144 | 131072 + 262144 = 393216 | 196608 + 262144 = 458752 | 229376 + 262144 = 491520
    # v: 262144 | 131072 + 393216 = 524288 -> S | trunc(S/2) = 262143 + 458752 = 720895 -> S | 262143 + 491520 -> S
    # the negative neuron is the mirror image (truncation toward zero keeps it symmetric)
    c = [262144, 393216, 458752, 491520]
    v = [262144, S, S, S]
    check(layer, x, spikes=[[0] * 4, [0] * 4], volts=[v, [-u for u in v]], currents=[c, [-u for u in c]])


def test_batch_samples_are_independent():
    layer = make_layer([[10, -3], [5, 5], [-7, -1]], bias=[0, -2, 0], threshold=[12, 100, 5])
    rng = np.random.default_rng(1)
    x = (rng.random((4, 6, 2)) < 0.5).astype(np.float32)
    s, v, c = layer.run(x, record=True)
    for b in range(6):
        s1, v1, c1 = layer.run(x[:, b:b + 1], record=True)
        np.testing.assert_array_equal(v[:, b], v1[:, 0])
        np.testing.assert_array_equal(c[:, b], c1[:, 0])
        np.testing.assert_array_equal(s[:, b], s1[:, 0])


def test_saturated_current_without_voltage_memory():
    # voltage decay 0 and no lateral: v(t) = c(t). The current saturates (ff = 381 * 4096 > 2^19 - 1); the
    # voltage bound is then exactly 2^19 - 1, so v needs no clip of its own, but it must be the clipped c,
    # from the first step on.
    layer = make_layer([[127, 127, 127]], bias=[0], threshold=[S], da=4096, db=0, weight_shift=12)
    assert layer.saturation_reachable(4) == (True, False)
    check(layer, np.ones((4, 3)), spikes=[[0] * 4], volts=[[S] * 4], currents=[[S] * 4])


def test_single_timestep_saturation():
    layer = make_layer([[127, 127, 127], [-127, -127, -127]], bias=[0, 0], threshold=[S, S], weight_shift=12)
    s, v, c = layer.run(np.ones((1, 1, 3), np.float32), record=True)
    assert c[0, 0].tolist() == [S, -S] and v[0, 0].tolist() == [S, -S] and s.sum() == 0
