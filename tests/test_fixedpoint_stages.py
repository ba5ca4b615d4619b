"""Integer primitives and the non-neuron stages: arith, ObservationQuantizer, GaussianEncoder, IntegerDecoder.

Expected values are Python's own integer arithmetic, a direct formula, or worked out by hand.
"""

import math

import numpy as np
import pytest

from lisan_deploy.fixedpoint import (STATE_MAX, GaussianEncoder, IntegerDecoder, ObservationQuantizer, div_trunc,
                                     div_trunc_pow2, saturate)
from lisan_deploy.fixedpoint.arith import quantize_decay, symmetric_limit
from lisan_deploy.fixedpoint.quantize import (gaussian_table, quantize_decoder, quantize_encoder, quantize_observation,
                                              tanh_table)

I32 = np.iinfo(np.int32)


# -- arith ----------------------------------------------------------------------------------------
def random_int32(n, seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(I32.min + 1, I32.max, size=n, dtype=np.int64).astype(np.int32)
    small = rng.integers(-5000, 5000, size=n).astype(np.int32)
    edge = np.array([0, 1, -1, 2, -2, 4095, -4095, 4096, -4096, 4097, -4097, I32.max, I32.min + 1], np.int32)
    return np.concatenate([x, small, edge])


@pytest.mark.parametrize("d", [1, 2, 3, 7, 10, 4096, 12345, 2 ** 20 + 3])
def test_div_trunc_matches_python_truncation(d):
    x = random_int32(3000, seed=d)
    got = div_trunc(x, d)
    assert got.dtype == np.int32
    # |a| < 2^31: the float quotient a / d never rounds across an integer, so int() truncates it exactly
    want = [int(a / d) for a in x.tolist()]
    exact = [(abs(a) // d) * (1 if a >= 0 else -1) for a in x.tolist()]
    assert want == exact  # Python's float truncation and exact integer truncation agree on these
    assert got.tolist() == exact


@pytest.mark.parametrize("shift", [1, 2, 5, 11, 12, 16, 20, 30])
def test_div_trunc_pow2_matches_python_truncation(shift):
    x = random_int32(3000, seed=100 + shift)
    # keep x + 2^shift - 1 inside int32 (the library's precondition: |x| well below 2^31 - 2^shift)
    x = x[np.abs(x.astype(np.int64)) < 2 ** 31 - 2 ** shift]
    got = div_trunc_pow2(x, shift)
    assert got.dtype == np.int32
    d = 1 << shift
    assert got.tolist() == [int(a / d) for a in x.tolist()]
    assert got.tolist() == div_trunc(x, d).tolist()


def test_truncation_examples():
    x = np.array([-7 * 2048, 7 * 2048, -1, 1, -4095, -4096, -4097], np.int32)
    assert div_trunc_pow2(x, 12).tolist() == [-3, 3, 0, 0, 0, -1, -1]
    assert div_trunc(x, 4096).tolist() == [-3, 3, 0, 0, 0, -1, -1]


def test_saturate():
    x = np.array([0, 5, -5, STATE_MAX, STATE_MAX + 1, -STATE_MAX - 1, 10 ** 9, -10 ** 9, I32.min + 1], np.int32)
    out = saturate(x)
    assert out is x  # in place
    assert x.tolist() == [0, 5, -5, STATE_MAX, STATE_MAX, -STATE_MAX, STATE_MAX, -STATE_MAX, -STATE_MAX]
    assert STATE_MAX == 2 ** 19 - 1
    assert saturate(np.array([100, -100, 7], np.int32), 7).tolist() == [7, -7, 7]


def test_quantize_decay_and_limits():
    assert quantize_decay(0.5) == 2048 and quantize_decay(0.75) == 3072
    assert quantize_decay(0.0) == 0 and quantize_decay(1.0) == 4096
    with pytest.raises(ValueError):
        quantize_decay(1.5)
    assert [symmetric_limit(b) for b in (2, 4, 8)] == [1, 7, 127]


# -- observation ----------------------------------------------------------------------------------
def test_observation_rounds_half_to_even_and_clips():
    q = ObservationQuantizer(np.ones(1, np.float32), np.zeros(1, np.float32), frac_bits=0, q_max=10)
    x = np.array([0.5, 1.5, 2.5, 3.5, -0.5, -1.5, -2.5, -3.5, 0.49999997, 2.5000002, 9.5, 10.4, 10.5, 11,
                  1e6, -1e6, np.inf, -np.inf, 0.0, -0.0], np.float32)[:, None]
    got = q.run(x)[:, 0]
    assert got.dtype == np.int32
    assert got.tolist() == [0, 2, 2, 4, 0, -2, -2, -4, 0, 3, 10, 10, 10, 10, 10, -10, 10, -10, 0, 0]


def test_observation_uses_float32_multiply_then_add():
    # Found by search: in float32, x * g = -1460.7940673828125 and + h = -1641.5 exactly, which rounds half to
    # even to -1642; the exact (float64) value -1641.49999... would round to -1641. Likewise -808.5 -> -808
    # (float64: -808.50005 -> -809).
    g, h = np.float32(602.3529663085938), np.float32(-180.70590209960938)
    q = ObservationQuantizer(np.array([g]), np.array([h]), frac_bits=10, q_max=3 * 1024)
    x = np.array([[-2.4251463413238525], [-1.042236328125]], np.float32)
    assert q.run(x)[:, 0].tolist() == [-1642, -808]
    assert q.run(x.astype(np.float64))[:, 0].tolist() == [-1642, -808]  # float64 input is cast to float32 first


def test_observation_quantizer_from_statistics():
    mean, var = np.array([1.0, -2.0, 0.0]), np.array([4.0, 0.25, 1.0])
    q = quantize_observation(mean, var, clip=3.0)
    assert q.frac_bits == 10 and q.q_max == 3072
    x = np.array([[1.0, -2.0, 0.0], [3.0, -1.5, 0.7], [100.0, -100.0, -2.9999], [2.0, -2.25, 1.0 / 1024]],
                 np.float32)
    # z = (x - mean) / sqrt(var + eps), in steps of 1/1024
    assert q.run(x).tolist() == [[0, 0, 0], [1024, 1024, 717], [3072, -3072, -3072], [512, -512, 1]]
    with pytest.raises(ValueError):
        ObservationQuantizer(np.ones(2), np.zeros(2, np.float32), 10, 5)  # float64 gain


# -- encoder --------------------------------------------------------------------------------------
def hand_encoder(coding="pop-det", table=(100, 80, 50, 20, 0), timesteps=4):
    return GaussianEncoder(centers=np.array([[0, 10]], np.int32), inv_width=np.array([[16, 8]], np.int32),
                           index_shift=4, table=np.array(table, np.int32), table_frac_bits=0, stim_bits=12,
                           threshold=4092, coding=coding, timesteps=timesteps)


def test_encoder_stimulation_by_hand():
    enc = hand_encoder()
    q = np.array([[3], [-2], [12], [9], [13], [100]], np.int32)
    # field 0 (M=0, S=16, R=4): j = (16 d + 8) >> 4 = d;   field 1 (M=10, S=8): j = (8 d + 8) >> 4 = round-half-up d/2
    # q=3:   d0=3 j=3 ->20 | d1=7 j=(56+8)>>4=4 -> 0 (last entry)
    # q=-2:  d0=2 j=2 ->50 | d1=12 j=6 -> min(6, 4)=4 -> 0
    # q=12:  d0=12 -> 0    | d1=2 j=(16+8)>>4=1 -> 80
    # q=9:   d0=9 -> 0     | d1=1 j=(8+8)>>4=1 -> 80
    # q=13:  d0=13 -> 0    | d1=3 j=(24+8)>>4=2 -> 50
    # q=100: 0, 0
    a = enc.stimulation(q)
    assert a.tolist() == [[20, 0], [50, 0], [0, 80], [0, 80], [0, 50], [0, 0]]
    # the direct formula, written out independently
    want = []
    for (qi,) in q.tolist():
        row = []
        for m, s in ((0, 16), (10, 8)):
            j = min((abs(qi - m) * s + 8) // 16, 4)
            row.append([100, 80, 50, 20, 0][j])
        want.append(row)
    assert a.tolist() == want


def test_quantized_encoder_follows_the_gaussian():
    rng = np.random.default_rng(3)
    mu = np.tile(np.linspace(-3, 3, 10), (4, 1)) + rng.normal(0, 0.1, (4, 10))
    sigma = np.sqrt(0.15) * rng.uniform(0.5, 2.0, (4, 10))
    enc = quantize_encoder(mu, sigma, "pop-det", 5, 0.999, obs_frac_bits=10, q_max=3072)
    assert enc.threshold == round(0.999 * 4096) == 4092
    assert enc.table[0] == 4096 and enc.table[-1] == 0
    q = rng.integers(-3072, 3073, size=(500, 4)).astype(np.int32)
    a = enc.stimulation(q).reshape(500, 4, 10)
    z = q[:, :, None] / 1024.0
    want = np.exp(-0.5 * ((z - mu) / sigma) ** 2) * 4096
    # centres rounded to 1/1024 (up to 0.0026 sigma here), index steps of sigma/256, |d/dz exp(-z^2/2)| <= 0.61,
    # integer table entries: (0.0026 + 0.002) * 0.61 * 4096 + 1 = 12.5 at most
    assert np.abs(a - want).max() <= 12.5
    assert np.abs(a - want).mean() < 1.5


def test_gaussian_table():
    t = gaussian_table()
    j = np.arange(t.size)
    np.testing.assert_array_equal(t[:-1], np.rint(np.exp(-0.5 * (j[:-1] / 256) ** 2) * 4096))
    assert t[-1] == 0 and np.all(t[:-1] > 0) and np.all(np.diff(t) <= 0)


def test_pop_det_spike_trains_by_hand():
    # table entries as stimulations A, picked by q = j (S = 2, R = 1: j = (2 d + 1) >> 1 = d)
    enc = GaussianEncoder(np.zeros((1, 1), np.int32), np.full((1, 1), 2, np.int32), 1,
                          np.array([4096, 2048, 1500, 4092, 0], np.int32), 0, 12, 4092, "pop-det", 5)
    q = np.arange(5, dtype=np.int32)[:, None]
    assert enc.stimulation(q)[:, 0].tolist() == [4096, 2048, 1500, 4092, 0]
    e = enc.run(q)
    assert e.shape == (5, 5, 1) and e.dtype == np.int32
    trains = e[:, :, 0].T.tolist()
    # A = 4096: u = 4096 > 4092 spike, u = 4; 4100 spike, 8; ... every step
    # A = 2048: 2048 | 4096 spike -> 4 | 2052 | 4100 spike -> 8 | 2056
    # A = 1500: 1500 | 3000 | 4500 spike -> 408 | 1908 | 3408
    # A = 4092: 4092 (not >) | 8184 spike -> 4092 | 8184 spike | ...
    # A = 0: never
    assert trains == [[1, 1, 1, 1, 1], [0, 1, 0, 1, 0], [0, 0, 1, 0, 0], [0, 1, 1, 1, 1], [0, 0, 0, 0, 0]]


def test_pop_coding_repeats_the_stimulation():
    enc = hand_encoder(coding="pop", timesteps=3)
    q = np.array([[3], [12]], np.int32)
    e = enc.run(q)
    assert e.shape == (3, 2, 2)
    assert e.tolist() == [[[20, 0], [0, 80]]] * 3


# -- decoder --------------------------------------------------------------------------------------
def hand_decoder():
    return IntegerDecoder(weights=np.array([[3, -2, 5]], np.int32), bias=np.array([7], np.int32),
                          index_mult=np.array([3], np.int32), index_shift=4,
                          table=np.array([-16000, -12000, -6000, 0, 6000, 12000, 16000], np.int32),
                          table_frac_bits=0, act_limit=2.0, scale=np.ones(1, np.float32))


def test_decoder_by_hand():
    dec = hand_decoder()
    counts = np.array([[2, 1, 0], [0, 5, 0], [5, 0, 5], [0, 5, 1], [0, 20, 0], [1, 0, 0]], np.int32)
    # p = 3 n0 - 2 n1 + 5 n2 + 7
    # [2,1,0]: p = 6-2+7 = 11; i = (11*3 + 8) >> 4 = 41 >> 4 = 2 -> table[2+3] = 12000
    # [0,5,0]: p = -3; i = -((9+8) >> 4) = -1 -> table[2] = -6000
    # [5,0,5]: p = 47; i = (141+8) >> 4 = 9 -> clip 3 -> 16000
    # [0,5,1]: p = 2; i = (6+8) >> 4 = 0 -> 0
    # [0,20,0]: p = -33; i = -((99+8) >> 4) = -6 -> clip -3 -> -16000
    # [1,0,0]: p = 10; i = (30+8) >> 4 = 2 -> 12000
    assert dec.pre_activation(counts)[:, 0].tolist() == [11, -3, 47, 2, -33, 10]
    y, action, p = dec.run(counts)
    assert p[:, 0].tolist() == [11, -3, 47, 2, -33, 10]
    assert y[:, 0].tolist() == [12000, -6000, 16000, 0, -16000, 12000]
    assert action.dtype == np.float32
    # action = y * 2 / 16384 (exact in float32 here)
    assert action[:, 0].tolist() == [1.46484375, -0.732421875, 1.953125, 0.0, -1.953125, 1.46484375]


def test_quantized_decoder_follows_tanh():
    rng = np.random.default_rng(5)
    w, b = rng.normal(0, 0.5, (2, 10)), rng.normal(0, 0.3, 2)
    T = 5
    dec = quantize_decoder(w, b, T, act_limit=1.5, bits=8)
    assert np.abs(dec.weights).max() == 127
    counts = rng.integers(0, T + 1, size=(400, 20)).astype(np.int32)
    y, action, _ = dec.run(counts)
    want = np.tanh((counts.reshape(400, 2, 10) / T * w).sum(-1) + b) * 1.5
    # 8-bit weights: pre-activation error <= 0.5 step per weight * 10 weights; tanh' <= 1
    assert np.abs(action - want).max() < 0.05
    # p / (T s) is the float pre-activation up to weight rounding
    p = dec.pre_activation(counts) / (T * dec.scale)
    assert np.abs(p - ((counts.reshape(400, 2, 10) / T * w).sum(-1) + b)).max() < 0.05


def test_tanh_table():
    t = tanh_table()
    L = t.size // 2
    assert L == 6 * 256 and t[L] == 0 and t[-1] == 16384 and t[0] == -16384
    np.testing.assert_array_equal(t, -t[::-1])
    assert t[L + 256] == round(math.tanh(1.0) * 16384)
