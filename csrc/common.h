// torchsph fused pair passes: shared helpers (the cubic spline of eq. 1, the minimum image, threads).
//
// Lean headers on purpose (issue 23: the build must stay near 30 s on 2 cores): ATen's Tensor, the dtype
// dispatch macro, the operator registry and the few factory functions used; not <torch/extension.h>.
#pragma once

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <c10/util/Optional.h>
#include <torch/library.h>

#include <cmath>
#include <cstdint>
#include <vector>
#ifdef _OPENMP
#include <omp.h>
#endif

namespace torchsph_ext {

constexpr double PI = 3.14159265358979323846;
//: regulariser of the Laplacian denominators r^2 + ETA2 h^2 (torchsph.sph.ETA2)
constexpr double ETA2 = 0.01;

// Normalisation of the cubic spline for support h (torchsph.kernels.kernel_norm).
inline double kernel_norm(double h, int dim) {
  if (dim == 1) return 4.0 / (3.0 * h);
  if (dim == 2) return 40.0 / (7.0 * PI * h * h);
  return 8.0 / (PI * h * h * h);
}

// The pair geometry shared by all passes: support, periodic axes (bit d) and their lengths.
struct Geom {
  double h = 0;
  int periodic = 0;
  double len[3] = {0, 0, 0};
};

inline Geom make_geom(double h, int64_t periodic, c10::ArrayRef<double> len) {
  Geom g;
  g.h = h;
  g.periodic = (int)periodic;
  for (size_t d = 0; d < len.size() && d < 3; ++d) g.len[d] = len[d];
  return g;
}

// x_i - x_j with the minimum image on periodic axes (torchsph.neighbors._wrap: d - L round(d / L), round half to
// even); returns |x_ij|^2 summed axis by axis (torchsph.sph.rowdot).
template <int D, typename T>
inline T displacement(const T* xi, const T* xj, const Geom& g, T* dx) {
  T r2 = 0;
  for (int d = 0; d < D; ++d) {
    T v = xi[d] - xj[d];
    if (g.periodic & (1 << d)) {
      const T L = (T)g.len[d];
      v = v - L * std::nearbyint(v / L);
    }
    dx[d] = v;
    r2 = d == 0 ? v * v : r2 + v * v;
  }
  return r2;
}

// W(r) and (dW/dr)/r of eq. 1 for r < h, in the operation order of torchsph.kernels.cubic_spline_and_grad
// (scale = 0 at r = 0, as there).
template <typename T>
struct Spline {
  T ih, lam, lam_h;
  Spline(double h, int dim) : ih((T)(1.0 / h)), lam((T)kernel_norm(h, dim)), lam_h((T)(kernel_norm(h, dim) / h)) {}
  // branch-free (both pieces evaluated, then selected): the inner/outer choice is unpredictable per pair
  inline void eval(T r, T& w, T& scale) const {
    const T q = r * ih;
    const T q2 = q * q;
    T om = T(1) - q;
    om = om < T(0) ? T(0) : om;
    const T om2 = om * om;
    const bool inner = q <= T(0.5);
    const T w_in = (T(6) * (q2 * q - q2) + T(1)) * lam, w_out = (T(2) * om2 * om) * lam;
    const T d_in = (T(6) * (T(3) * q2 - T(2) * q)) * lam_h, d_out = (T(-6) * om2) * lam_h;
    w = inner ? w_in : w_out;
    const T dw = inner ? d_in : d_out;
    scale = r > T(0) ? dw / (r > T(0) ? r : T(1)) : T(0);
  }
  inline T value(T r) const {
    const T q = r * ih;
    const T q2 = q * q;
    if (q <= T(0.5)) return (T(6) * (q2 * q - q2) + T(1)) * lam;
    T om = T(1) - q;
    om = om < T(0) ? T(0) : om;
    return (T(2) * (om * om) * om) * lam;
  }
};

// torch's intra-op thread count (torch.set_num_threads), at least 1.
inline int threads() {
  int n = at::get_num_threads();
  return n < 1 ? 1 : n;
}

// A contiguous block [b, e) of n rows for thread t of nt (static schedule, deterministic).
inline void block_of(int64_t n, int t, int nt, int64_t& b, int64_t& e) {
  b = n * t / nt;
  e = n * (t + 1) / nt;
}

inline void check_cpu(const at::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), "torchsph_ext: ", name, " must be a CPU tensor");
}

// Threads for a loop over n rows: torch's count, fewer for small loops (a fork costs ~ a few µs).
inline int threads_for(int64_t n) {
  int64_t nt = threads();
  const int64_t most = n / 256;
  if (most < nt) nt = most;
  return nt < 1 ? 1 : (int)nt;
}

// f(t, nt) on nt threads (OpenMP; once with (0, 1) for nt = 1 or without OpenMP).
template <typename F>
inline void parallel(int nt, F&& f) {
#ifdef _OPENMP
  if (nt > 1) {
#pragma omp parallel num_threads(nt)
    { f(omp_get_thread_num(), omp_get_num_threads()); }
    return;
  }
#endif
  f(0, 1);
}

// f(b, e) over static blocks of [0, n).
template <typename F>
inline void parallel_rows(int64_t n, F&& f) {
  parallel(threads_for(n), [&](int t, int nt) {
    int64_t b, e;
    block_of(n, t, nt, b, e);
    f(b, e);
  });
}

}  // namespace torchsph_ext

