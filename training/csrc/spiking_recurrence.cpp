// The spiking recurrence of training/neurons.py, forward and closed-form backward, as native loops.
//
// The equations are those of training/neurons.py's docstring (the Python implementation there is the
// specification and the fallback; tests compare the two). On this kind of machine the recurrence is
// bound by memory traffic, not arithmetic, so the loops are written to touch memory as little as
// possible:
// - without lateral weights every neuron is independent over time: a block of neurons is carried
//   through all T timesteps in registers and local arrays, and memory sees only the feedforward input
//   read once and V, O written once;
// - with lateral weights the timesteps couple all neurons through W_N O(t-1) (a matrix product,
//   at::mm, the same BLAS as torch), so the loop runs step by step, one vectorised pass each.
// - members: W_N may also be (K, N, N), K independent networks in one call; batch rows
//   [k B/K, (k+1) B/K) are member k's and see only W_N[k], and dL/dW_N is (K, N, N). The elementwise
//   passes are unchanged; each lateral product is one at::mm per member on copies of its rows and of
//   W_N[k] (see own()), so that a member's bits equal those of a separate call with its rows and W_N[k].
//   (at::bmm_out on (K, B/K, N) views does not: measured with torch's MKL build, float32 and float64, it
//   differs from a per-member mm even for K = 1 in the small forward and backward products (ATen sends
//   small batched products to its own loop) and in the larger dL/dW_N products.)
// Bursts (max_spikes M > 1, soft reset only): O = min(floor(V / Vth), M), and dO/dV the sum of the
// surrogates at the staircase's M steps, in training/surrogate.py's operations and order.
// The loops are branch-free (a comparison selects 0 or 1), index with int64_t and use restrict-qualified
// pointers, so that the compiler vectorises them (check with -fopt-info-vec).
//
// Built with -ffp-contract=off so that every product and sum is rounded separately, as torch's own
// elementwise kernels round them: the forward gives the Python path's bits; the backward agrees with it
// to rounding (torch's addcmul may fuse its multiply-add).

#include <torch/extension.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <vector>

namespace {

constexpr int64_t kBlock = 256;   // neurons carried through time together (fits L1 with its state)
constexpr int64_t kGrain = 8192;  // elements per parallel chunk: below it one thread is faster

// The spike O = [V > Vth] as a 0/1 value, written as a select: gcc vectorises a select, but not a
// bool-to-float conversion inside these loops.
template <typename S>
inline S step(S v, S vth) { return v > vth ? S(1) : S(0); }
// The surrogate dO/dV of lisan_deploy.config.Surrogate (values in the order of its `code`), in the
// operations and order of training/surrogate.py: SHAPE 0, the rectangle [|V - Vth| < window] (a select);
// SHAPE 1, the fast sigmoid 1 / (1 + |V - Vth| / window)^2.
template <typename S, int SHAPE>
inline S surrogate(S v, S vth, S win) {
  if constexpr (SHAPE == 0) {
    return std::abs(v - vth) < win ? S(1) : S(0);
  } else {
    const S u = S(1) + std::abs(v - vth) / win;
    return S(1) / (u * u);
  }
}

// The spikes O(V) a neuron fires in one step: [V > Vth], or with bursts (BURST: M > 1 spikes a step,
// soft reset only) min(floor(V / Vth), M), at least 0, in the operations of training/surrogate.py's
// spike_counts.
template <typename S, bool BURST>
inline S spikes_at(S v, S vth, S m) {
  if constexpr (BURST) {
    return std::min(std::max(std::floor(v / vth), S(0)), m);
  } else {
    return step(v, vth);
  }
}
// dO/dV: the surrogate at the threshold, or with bursts the sum of the surrogates at the staircase's
// steps thr[0..m) = k Vth, k = 1..m, added in that order (training/surrogate.py's burst_surrogate).
template <typename S, int SHAPE, bool BURST>
inline S surrogate_at(S v, const S* thr, int64_t m, S win) {
  S out = surrogate<S, SHAPE>(v, thr[0], win);
  if constexpr (BURST) {
    for (int64_t k = 1; k < m; ++k) out += surrogate<S, SHAPE>(v, thr[k], win);
  }
  return out;
}

// Forward, no lateral term: neurons [lo, hi) of n = B*N through all T timesteps. The time loop writes
// only V; O = [V > Vth] follows in a second sweep (one output stream per loop is markedly faster here
// than two, and O(t-1) inside the loop is recomputed from V(t-1), the same comparison).
template <typename S, bool HARD, bool BURST>
void forward_independent(const S* __restrict ff, S* __restrict volts, S* __restrict spikes, int64_t T,
                         int64_t n, int64_t lo, int64_t hi, S a, S beta, S vth, S m) {
  alignas(64) S c[kBlock], v[kBlock];
  for (int64_t b0 = lo; b0 < hi; b0 += kBlock) {
    const int64_t w = std::min(kBlock, hi - b0);
    {  // t = 1: V(0) = O(0) = I(0) = 0, so V(1) = I(1)
      const S* __restrict f = ff + b0;
      S* __restrict vo = volts + b0;
      for (int64_t i = 0; i < w; ++i) {
        const S x = f[i];
        c[i] = x, v[i] = x, vo[i] = x;
      }
    }
    for (int64_t t = 1; t < T; ++t) {
      const S* __restrict f = ff + t * n + b0;
      S* __restrict vo = volts + t * n + b0;
      for (int64_t i = 0; i < w; ++i) {
        const S si = spikes_at<S, BURST>(v[i], vth, m);                 // O(t-1) = [V(t-1) > Vth]
        const S ci = c[i] * a + f[i];                                     // I(t) = a I(t-1) + W x(t) + b
        const S vi = (HARD ? (v[i] * beta) * (S(1) - si) : (v[i] - si * vth) * beta) + ci;
        c[i] = ci, v[i] = vi, vo[i] = vi;
      }
    }
  }
  for (int64_t t = 0; t < T; ++t) {
    const S* __restrict vo = volts + t * n;
    S* __restrict so = spikes + t * n;
    for (int64_t i = lo; i < hi; ++i) so[i] = spikes_at<S, BURST>(vo[i], vth, m);  // O(t) = [V(t) > Vth]
  }
}

// Forward, one timestep t >= 1 with the lateral input lat = W_N O(t-1), elements [lo, hi). LAT_CUR (Xylo's
// neuron model): the lateral input joins the current, I(t) = a I(t-1) + F(t) + W_N O(t-1), rather than
// the voltage.
template <typename S, bool HARD, bool BURST, bool LAT_CUR>
void forward_step(const S* __restrict f, S* __restrict c, const S* __restrict v_prev,
                  const S* __restrict s_prev, const S* __restrict lat, S* __restrict v, S* __restrict s,
                  int64_t lo, int64_t hi, S a, S beta, S vth, S m) {
  for (int64_t i = lo; i < hi; ++i) {
    const S ci = LAT_CUR ? (c[i] * a + f[i]) + lat[i] : c[i] * a + f[i];
    const S vr = HARD ? (v_prev[i] * beta) * (S(1) - s_prev[i]) : (v_prev[i] - s_prev[i] * vth) * beta;
    const S vi = LAT_CUR ? vr + ci : (vr + ci) + lat[i];                 // + W_N O(t-1)
    c[i] = ci, v[i] = vi, s[i] = spikes_at<S, BURST>(vi, vth, m);
  }
}

// Backward, one timestep t < T-1 (dv_next = dL/dV(t+1), gf_next = dL/dI(t+1), lat_back =
// (dL/dV(t+1)) W_N, or (dL/dI(t+1)) W_N in Xylo's neuron model), elements [lo, hi). Writes dL/dV(t) to dv
// and dL/dI(t) to gf.
template <typename S, bool HARD, int SHAPE, bool BURST>
void backward_step(const S* __restrict g, const S* __restrict v, const S* __restrict s,
                   const S* __restrict dv_next, const S* __restrict gf_next, const S* __restrict lat_back,
                   S* __restrict dv, S* __restrict gf, int64_t lo, int64_t hi, S a, S beta, S vth, S win,
                   const S* __restrict thr, int64_t m) {
  for (int64_t i = lo; i < hi; ++i) {
    // O(t) enters V(t+1) through the reset and the lateral term; V(t) through the decay.
    const S dn = dv_next[i], vi = v[i];
    const S ds = (HARD ? g[i] + dn * (vi * -beta) : g[i] + dn * (-beta * vth)) + lat_back[i];
    const S surr = surrogate_at<S, SHAPE, BURST>(vi, thr, m, win);  // dO/dV
    const S d = HARD ? ds * surr + dn * ((S(1) - s[i]) * beta) : ds * surr + dn * beta;
    dv[i] = d;
    gf[i] = d + gf_next[i] * a;                                      // dL/dI(t) = dL/dV(t) + a dL/dI(t+1)
  }
}

// Backward, no lateral term: neurons [lo, hi) through all T timesteps, newest first. O(t) is
// recomputed as [V(t) > Vth] rather than read: one input stream fewer.
template <typename S, bool HARD, int SHAPE, bool BURST>
void backward_independent(const S* __restrict gs, const S* __restrict volts,
                          S* __restrict grad_ff, int64_t T, int64_t n, int64_t lo, int64_t hi, S a, S beta,
                          S vth, S win, const S* __restrict thr, int64_t m) {
  alignas(64) S dv[kBlock], gfb[kBlock];
  for (int64_t b0 = lo; b0 < hi; b0 += kBlock) {
    const int64_t w = std::min(kBlock, hi - b0);
    {  // t = T-1: O(T-1) feeds nothing later
      const int64_t o = (T - 1) * n + b0;
      const S* __restrict g = gs + o;
      const S* __restrict v = volts + o;
      S* __restrict gf = grad_ff + o;
      for (int64_t i = 0; i < w; ++i) {
        const S d = g[i] * surrogate_at<S, SHAPE, BURST>(v[i], thr, m, win);
        dv[i] = d, gfb[i] = d, gf[i] = d;
      }
    }
    for (int64_t t = T - 2; t >= 0; --t) {
      const S* __restrict g = gs + t * n + b0;
      const S* __restrict v = volts + t * n + b0;
            S* __restrict gf = grad_ff + t * n + b0;
      for (int64_t i = 0; i < w; ++i) {
        const S dn = dv[i], vi = v[i];
        const S ds = HARD ? g[i] + dn * (vi * -beta) : g[i] + dn * (-beta * vth);
        const S surr = surrogate_at<S, SHAPE, BURST>(vi, thr, m, win);
        const S d = HARD ? ds * surr + dn * ((S(1) - step(vi, vth)) * beta) : ds * surr + dn * beta;
        const S gi = d + gfb[i] * a;
        dv[i] = d, gfb[i] = gi, gf[i] = gi;
      }
    }
  }
}

// The number of members K of a (K, N, N) lateral tensor, 0 for one (N, N) matrix; checks the shapes
// against a batch of B rows of N neurons.
int64_t lateral_members(const at::Tensor& lateral, int64_t B, int64_t N) {
  TORCH_CHECK((lateral.dim() == 2 || (lateral.dim() == 3 && lateral.size(0) >= 1)) &&
                  lateral.size(-2) == N && lateral.size(-1) == N,
              "lateral must be (", N, ", ", N, ") or (K, ", N, ", ", N, ") for N = ", N, " neurons, got ",
              lateral.sizes());
  if (lateral.dim() == 2) return 0;
  const int64_t K = lateral.size(0);
  TORCH_CHECK(B % K == 0, "a batch of ", B, " rows does not split into K = ", K,
              " members (lateral ", lateral.sizes(), "): B must be divisible by K");
  return K;
}

// x copied into its own allocation. torch's MKL can round a product of the same numbers differently with
// where an operand sits in memory (measured on an AMD EPYC, float32 and float64: a (1, 5) x (5, 5) product
// one ulp off with W_N[k] 200 bytes into its tensor, and with the spikes' row at some offsets). A fresh
// allocation is always 64-byte aligned, so products of copies give a member's rows the bits of its own
// call, whatever their offsets in the batch.
at::Tensor own(const at::Tensor& x) { return x.clone(at::MemoryFormat::Contiguous); }

// W_N (or W_N^T) of each member in its own allocation; one (N, N) matrix is one member.
std::vector<at::Tensor> lateral_weights(const at::Tensor& lateral, int64_t members, bool transpose) {
  std::vector<at::Tensor> weights;
  for (int64_t k = 0; k < std::max<int64_t>(members, 1); ++k) {
    auto w = own(members ? lateral[k] : lateral);
    weights.push_back(transpose ? w.t() : w);
  }
  return weights;
}

// out[rows_k] = x[rows_k] weights[k] for every member k (its B/K rows; one member: all rows), one mm per
// member (see the top of this file for why not at::bmm_out).
void lateral_product(at::Tensor& out, const at::Tensor& x, const std::vector<at::Tensor>& weights) {
  const int64_t K = weights.size(), m = x.size(0) / K;
  for (int64_t k = 0; k < K; ++k) out.narrow(0, k * m, m).copy_(at::mm(own(x.narrow(0, k * m, m)), weights[k]));
}

// The staircase's steps k Vth (k = 1..m) as the Python path rounds them: the double product, then S.
template <typename S>
std::vector<S> thresholds(double vth, int64_t m) {
  std::vector<S> thr(m);
  for (int64_t k = 0; k < m; ++k) thr[k] = static_cast<S>(static_cast<double>(k + 1) * vth);
  return thr;
}

template <typename S>
void check_operand(const at::Tensor& x, const char* what) {
  TORCH_CHECK(x.dim() == 3 && x.is_contiguous() && x.scalar_type() == c10::CppTypeToScalarType<S>::value,
              what, " must be a contiguous (T, B, N) tensor");
}

}  // namespace

// feedforward (T, B, N), lateral none, (N, N) or (K, N, N) -> {spikes, volts}, both (T, B, N).
std::vector<at::Tensor> recurrence_forward(at::Tensor feedforward, c10::optional<at::Tensor> lateral,
                                           double a, double beta, double vth, bool hard, int64_t max_spikes,
                                           bool lateral_in_current) {
  TORCH_CHECK(feedforward.dim() == 3 && feedforward.size(0) >= 1, "feedforward must be (T >= 1, B, N)");
  TORCH_CHECK(max_spikes >= 1 && (max_spikes == 1 || !hard), "max_spikes must be 1, or above 1 with the soft reset");
  const bool burst = max_spikes > 1;
  TORCH_CHECK(feedforward.device().is_cpu(), "the native recurrence runs on CPU tensors");
  auto ff = feedforward.contiguous();
  const int64_t T = ff.size(0), B = ff.size(1), N = ff.size(2), n = B * N;
  auto spikes = at::empty_like(ff), volts = at::empty_like(ff);
  const bool has_lat = lateral.has_value() && lateral->defined();
  const int64_t members = has_lat ? lateral_members(*lateral, B, N) : 0;
  AT_DISPATCH_FLOATING_TYPES(ff.scalar_type(), "recurrence_forward", [&] {
    using S = scalar_t;
    const S sa = a, sb = beta, sv = vth, sm = static_cast<S>(max_spikes);
    S* F = ff.data_ptr<S>();
    S* V = volts.data_ptr<S>();
    S* O = spikes.data_ptr<S>();
    if (!has_lat) {
      at::parallel_for(0, n, kGrain, [&](int64_t lo, int64_t hi) {
        const auto f = burst ? forward_independent<S, false, true>
                             : (hard ? forward_independent<S, true, false> : forward_independent<S, false, false>);
        f(F, V, O, T, n, lo, hi, sa, sb, sv, sm);
      });
      return;
    }
    auto current = ff[0].clone();
    const auto lat_t = lateral_weights(*lateral, members, /*transpose=*/true);
    auto lat_in = at::empty({B, N}, ff.options());
    volts[0].copy_(current);  // V(0) = O(0) = 0, so V(1) = I(1)
    spikes[0].copy_(burst ? at::div(volts[0], vth).floor_().clamp_(0, max_spikes) : at::gt(volts[0], vth));
    S* C = current.data_ptr<S>();
    S* L = lat_in.data_ptr<S>();
    for (int64_t t = 1; t < T; ++t) {
      lateral_product(lat_in, spikes[t - 1], lat_t);
      at::parallel_for(0, n, kGrain, [&](int64_t lo, int64_t hi) {
        const auto f = lateral_in_current
            ? (burst ? forward_step<S, false, true, true>
                     : (hard ? forward_step<S, true, false, true> : forward_step<S, false, false, true>))
            : (burst ? forward_step<S, false, true, false>
                     : (hard ? forward_step<S, true, false, false> : forward_step<S, false, false, false>));
        f(F + t * n, C, V + (t - 1) * n, O + (t - 1) * n, L, V + t * n, O + t * n, lo, hi, sa, sb, sv, sm);
      });
    }
  });
  return {spikes, volts};
}

// dL/dO (T, B, N) -> {dL/d feedforward (T, B, N), dL/dW_N (N, N), (K, N, N) with members, or undefined}.
std::vector<at::Tensor> recurrence_backward(at::Tensor grad_spikes, at::Tensor spikes, at::Tensor volts,
                                            c10::optional<at::Tensor> lateral, double a, double beta,
                                            double vth, double window, bool hard, int64_t shape,
                                            int64_t max_spikes, bool lateral_in_current) {
  TORCH_CHECK(shape == 0 || shape == 1, "surrogate shape must be 0 (rectangle) or 1 (fast sigmoid)");
  TORCH_CHECK(max_spikes >= 1 && (max_spikes == 1 || !hard), "max_spikes must be 1, or above 1 with the soft reset");
  const bool burst = max_spikes > 1;
  TORCH_CHECK(volts.dim() == 3 && volts.size(0) >= 1 && volts.device().is_cpu(),
              "volts must be a CPU (T >= 1, B, N) tensor");
  TORCH_CHECK(grad_spikes.sizes() == volts.sizes() && spikes.sizes() == volts.sizes(),
              "grad_spikes, spikes and volts must have one shape");
  auto gs = grad_spikes.contiguous();
  const int64_t T = volts.size(0), B = volts.size(1), N = volts.size(2), n = B * N;
  const bool has_lat = lateral.has_value() && lateral->defined();
  const int64_t members = has_lat ? lateral_members(*lateral, B, N) : 0;
  auto grad_ff = at::empty_like(volts);
  at::Tensor grad_lat;
  AT_DISPATCH_FLOATING_TYPES(volts.scalar_type(), "recurrence_backward", [&] {
    using S = scalar_t;
    check_operand<S>(gs, "grad_spikes");
    check_operand<S>(spikes, "spikes");
    check_operand<S>(volts, "volts");
    const S sa = a, sb = beta, sv = vth, sw = window;
    const std::vector<S> thr_v = thresholds<S>(vth, max_spikes);
    const S* thr = thr_v.data();
    const S* G = gs.data_ptr<S>();
    const S* V = volts.data_ptr<S>();
    const S* O = spikes.data_ptr<S>();
    S* GF = grad_ff.data_ptr<S>();
    if (!has_lat) {
      at::parallel_for(0, n, kGrain, [&](int64_t lo, int64_t hi) {
        const auto f = burst ? (shape ? backward_independent<S, false, 1, true> : backward_independent<S, false, 0, true>)
                     : hard  ? (shape ? backward_independent<S, true, 1, false> : backward_independent<S, true, 0, false>)
                             : (shape ? backward_independent<S, false, 1, false> : backward_independent<S, false, 0, false>);
        f(G, V, GF, T, n, lo, hi, sa, sb, sv, sw, thr, max_spikes);
      });
      return;
    }
    const auto lat_w = lateral_weights(*lateral, members, /*transpose=*/false);
    auto grad_v = at::empty_like(volts);  // dL/dV(t), kept for dL/dW_N
    auto lat_back = at::empty({B, N}, volts.options());
    S* DV = grad_v.data_ptr<S>();
    const S* LB = lat_back.data_ptr<S>();
    for (int64_t i = 0; i < n; ++i) {  // t = T-1: O(T-1) feeds nothing later
      const S v = V[(T - 1) * n + i];
      const S surr = burst ? (shape ? surrogate_at<S, 1, true>(v, thr, max_spikes, sw)
                                    : surrogate_at<S, 0, true>(v, thr, max_spikes, sw))
                           : (shape ? surrogate<S, 1>(v, sv, sw) : surrogate<S, 0>(v, sv, sw));
      DV[(T - 1) * n + i] = G[(T - 1) * n + i] * surr;
      GF[(T - 1) * n + i] = DV[(T - 1) * n + i];
    }
    for (int64_t t = T - 2; t >= 0; --t) {
      // dL/dO(t) through W_N O(t): into V(t+1), or into I(t+1) in Xylo's neuron model
      lateral_product(lat_back, lateral_in_current ? grad_ff[t + 1] : grad_v[t + 1], lat_w);
      at::parallel_for(0, n, kGrain, [&](int64_t lo, int64_t hi) {
        const auto f = burst ? (shape ? backward_step<S, false, 1, true> : backward_step<S, false, 0, true>)
                     : hard  ? (shape ? backward_step<S, true, 1, false> : backward_step<S, true, 0, false>)
                             : (shape ? backward_step<S, false, 1, false> : backward_step<S, false, 0, false>);
        f(G + t * n, V + t * n, O + t * n, DV + (t + 1) * n, GF + (t + 1) * n, LB, DV + t * n, GF + t * n, lo, hi,
          sa, sb, sv, sw, thr, max_spikes);
      });
    }
    // dL/dW_N = sum_t dL/dV(t+1)^T O(t) (dL/dI(t+1) in Xylo's neuron model), one product over all
    // timesteps per member (its rows of all timesteps: (T-1, K, B/K, N) -> (K, (T-1) B/K, N)); one (N, N)
    // matrix is one member.
    const int64_t K = std::max<int64_t>(members, 1), m = B / K;
    auto by_member = [&](const at::Tensor& x) {
      return x.reshape({T - 1, K, m, N}).permute({1, 0, 2, 3}).reshape({K, (T - 1) * m, N});
    };
    auto gv = by_member((lateral_in_current ? grad_ff : grad_v).slice(0, 1)), sp = by_member(spikes.slice(0, 0, T - 1));
    grad_lat = at::empty({K, N, N}, volts.options());
    for (int64_t k = 0; k < K; ++k) grad_lat[k].copy_(own(gv[k]).t().mm(own(sp[k])));
    if (!members) grad_lat = grad_lat[0];
  });
  return {grad_ff, grad_lat};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  namespace py = pybind11;
  m.def("forward", &recurrence_forward, "spiking recurrence, forward", py::arg("feedforward"), py::arg("lateral"),
        py::arg("a"), py::arg("beta"), py::arg("vth"), py::arg("hard"), py::arg("max_spikes") = 1,
        py::arg("lateral_in_current") = false);
  m.def("backward", &recurrence_backward, "spiking recurrence, closed-form backward", py::arg("grad_spikes"),
        py::arg("spikes"), py::arg("volts"), py::arg("lateral"), py::arg("a"), py::arg("beta"), py::arg("vth"),
        py::arg("window"), py::arg("hard"), py::arg("shape"), py::arg("max_spikes") = 1,
        py::arg("lateral_in_current") = false);
}
