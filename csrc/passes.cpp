// torchsph fused pair passes: one loop over the rows of a step's pair CSR per physics sum (torchsph_ext::*).
//
// A CSR (ptr, col, val) holds, per fluid target i, the sources j within h and val_ij = V_j grad W_ij (built by
// cell_pairs). Every pass below is one parallel loop over targets that reads x_j or a field at j, forms the pair
// term of its equation and sums it; nothing per pair is written. The Jacobi op runs a whole pressure solve
// (torchsph.pressure._jacobi) with the elementwise updates of each iteration inside the loop.
#include "common.h"

namespace torchsph_ext {
namespace {

struct Csr {
  const int32_t* ptr;
  const int32_t* col;
  int64_t n;  // rows
};

Csr csr_of(const at::Tensor& ptr, const at::Tensor& col) {
  check_cpu(ptr, "ptr");
  TORCH_CHECK(ptr.scalar_type() == at::kInt && col.scalar_type() == at::kInt && ptr.is_contiguous() &&
                  col.is_contiguous(),
              "torchsph_ext: ptr and col must be contiguous int32");
  return {ptr.data_ptr<int32_t>(), col.data_ptr<int32_t>(), ptr.numel() - 1};
}

inline at::Tensor cont(const at::Tensor& t, const at::Tensor& like) {
  return t.to(like.scalar_type()).contiguous();
}

// Per-target broadcastable scalar: a tensor of n values or of 1 (then the same for every target).
template <typename T>
struct PerRow {
  const T* p;
  bool all;
  inline T operator[](int64_t i) const { return all ? p[0] : p[i]; }
};

template <typename T>
PerRow<T> per_row(const at::Tensor& t) {
  return {t.data_ptr<T>(), t.numel() == 1};
}

// ---------------------------------------------------------------------------------------------- stored-value sums
// out_i = sum_j val_ij p_j  (N, D): G p of torchsph.pressure.PairOperator
template <int D, typename T>
void matvec_impl(Csr c, const T* val, const T* p, T* out) {
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      T a[3] = {0, 0, 0};
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const T pj = p[c.col[q]];
        for (int d = 0; d < D; ++d) a[d] += val[(int64_t)q * D + d] * pj;
      }
      for (int d = 0; d < D; ++d) out[i * D + d] = a[d];
    }
  });
}

at::Tensor csr_matvec(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_, const at::Tensor& p_) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto p = cont(p_, val);
  const int D = (int)val.size(1);
  auto out = at::empty({c.n, D}, val.options());
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "csr_matvec", [&] {
    (D == 2 ? matvec_impl<2, scalar_t> : matvec_impl<3, scalar_t>)(c, val.data_ptr<scalar_t>(),
                                                                   p.data_ptr<scalar_t>(), out.data_ptr<scalar_t>());
  });
  return out;
}

// out_i = sum_d sum_j val_ij,d u_j,d  (N,): sum_d G_d u_d
template <int D, typename T>
void vdot_impl(Csr c, const T* val, const T* u, T* out) {
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      T a[3] = {0, 0, 0};
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const T* uj = u + (int64_t)c.col[q] * D;
        for (int d = 0; d < D; ++d) a[d] += val[(int64_t)q * D + d] * uj[d];
      }
      T s = a[0];
      for (int d = 1; d < D; ++d) s += a[d];
      out[i] = s;
    }
  });
}

at::Tensor csr_vdot(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_, const at::Tensor& u_) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto u = cont(u_, val);
  const int D = (int)val.size(1);
  auto out = at::empty({c.n}, val.options());
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "csr_vdot", [&] {
    (D == 2 ? vdot_impl<2, scalar_t> : vdot_impl<3, scalar_t>)(c, val.data_ptr<scalar_t>(), u.data_ptr<scalar_t>(),
                                                               out.data_ptr<scalar_t>());
  });
  return out;
}

// The VFSPH factor A_i = zeta_i |g_i|^2 / m_i + sum_j (zeta_j / m_j) |val_ij|^2, m = rho V0 (physics.md §A.1;
// torchsph.pressure.dfsph_factor).
template <int D, typename T>
void factor_impl(Csr c, const T* val, const T* g, const T* rho, const T* zeta, T V0, T* out) {
  std::vector<T> w(c.n);
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) w[i] = zeta[i] / (rho[i] * V0);
  });
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      T s = 0;
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const T* v = val + (int64_t)q * D;
        T g2 = v[0] * v[0];
        for (int d = 1; d < D; ++d) g2 += v[d] * v[d];
        s += w[c.col[q]] * g2;
      }
      T gg = g[i * D] * g[i * D];
      for (int d = 1; d < D; ++d) gg += g[i * D + d] * g[i * D + d];
      out[i] = zeta[i] * gg / (rho[i] * V0) + s;
    }
  });
}

at::Tensor csr_factor(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_, const at::Tensor& g_,
                      const at::Tensor& rho_, const at::Tensor& zeta_, double V0) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto g = cont(g_, val), rho = cont(rho_, val), zeta = cont(zeta_, val);
  const int D = (int)val.size(1);
  auto out = at::empty({c.n}, val.options());
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "csr_factor", [&] {
    using T = scalar_t;
    (D == 2 ? factor_impl<2, T> : factor_impl<3, T>)(c, val.data_ptr<T>(), g.data_ptr<T>(), rho.data_ptr<T>(),
                                                     zeta.data_ptr<T>(), (T)V0, out.data_ptr<T>());
  });
  return out;
}

// ---------------------------------------------------------------------------------------------- the Jacobi solve
// A whole pressure pass (torchsph.pressure._jacobi with a convergence check after every iteration).
// Start (torchsph.pressure._jacobi_start): ub_i = sum_b val_ib.v_b over the wall CSR; inv_i = 1/(dt^2 V0 A_i) where
// A_i > A_min = 1e-6 A_ref/(rho_i V0) (A_ref < 0: A_min = 0), else 0; with p_init the warm start p = p_init/2 is
// applied once. Iteration it (torchsph.pressure._jacobi_iterations):
//   r_i = max(phi_i - 1 + dt D_i, 0) (or max(dt D_i, 0) without phi), 0 where nn_i < n_min;
//   err_s = sum_{i in s} r_i / counts_s; active_s &= (it < min_it or err_s > tol) and it < max_it;
//   p_i = r_i inv_i on active scenes; a_i = -(p_i g_i + sum_j val_ij p_j)/rho_i; u += dt zeta a; a_total += a;
//   P += p; iters_s += active_s;
// with D_i = u_i.g_i - sum_j val_ij.u_j - ub_i. It stops after the first iteration in which no scene is active;
// that iteration's update would add zeros and is skipped.
template <int D, typename T>
struct Jacobi {
  Csr c;
  const T *val, *g, *rho, *zeta;
  T dt;

  // a_i = -(p_i g_i + sum_j val_ij p_j)/rho_i; u += dt zeta a; a_total += a; P += p
  // With active, rows of the scenes that are not active are left alone: pairs never cross scenes and p = 0 on
  // those scenes, so their update would add zeros.
  void apply(const T* p, T* u, T* at, T* P, const int64_t* scene = nullptr, const uint8_t* active = nullptr) const {
    parallel_rows(c.n, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) {
        if (active && !active[scene[i]]) continue;
        T a[3] = {0, 0, 0};
        for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
          const T pj = p[c.col[q]];
          for (int d = 0; d < D; ++d) a[d] += val[(int64_t)q * D + d] * pj;
        }
        const T pi = p[i], f = dt * zeta[i];
        for (int d = 0; d < D; ++d) {
          const T ad = -(pi * g[i * D + d] + a[d]) / rho[i];
          u[i * D + d] += f * ad;
          at[i * D + d] += ad;
        }
        P[i] += pi;
      }
    });
  }
};

template <int D, typename T>
void jacobi_impl(Csr c, const T* val, const T* g, Csr cb, const T* bval, const T* vb, T* u, T* at, T* P,
                 const T* A, const T* rho, const T* zeta, const T* p_init, const T* phi, const int64_t* nn,
                 int64_t n_min, T dt, T V0, double A_ref, const int64_t* scene, const T* counts, int64_t S, T tol,
                 int64_t min_it, int64_t max_it, int64_t* iters, T* err) {
  const int64_t N = c.n;
  std::vector<T> r(N), p(N), inv(N), ub;
  const Jacobi<D, T> J{c, val, g, rho, zeta, dt};
  if (vb) {
    ub.resize(N);
    vdot_impl<D, T>(cb, bval, vb, ub.data());
  }
  const T floor_c = (T)(1e-6 * A_ref);
  parallel_rows(N, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      const T A_min = A_ref < 0 ? T(0) : floor_c / (rho[i] * V0);
      const T Ai = A[i] < (T)1e-300 ? (T)1e-300 : A[i];
      inv[i] = A[i] > A_min ? T(1) / (dt * dt * V0 * Ai) : T(0);
      at[i * D] = at[i * D + 1] = T(0);
      if (D == 3) at[i * D + 2] = T(0);
      P[i] = T(0);
    }
  });
  if (p_init) {
    parallel_rows(N, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) p[i] = T(0.5) * p_init[i];
    });
    J.apply(p.data(), u, at, P);
  }
  std::vector<uint8_t> active(S, 1);
  const int nt = threads_for(N);
  std::vector<double> part((size_t)nt * S);
  for (int64_t s = 0; s < S; ++s) iters[s] = 0;
  bool any = true;
  int used = 1;
  const T* pub = vb ? ub.data() : nullptr;
  for (int64_t it = 0; any; ++it) {
    // r and the per-scene residual sums (per thread, added in thread order: deterministic)
    std::fill(part.begin(), part.end(), 0.0);
    parallel(nt, [&](int t, int ntt) {
      if (t == 0) used = ntt;
      int64_t b, e;
      block_of(N, t, ntt, b, e);
      double* ps = part.data() + (size_t)t * S;
      for (int64_t i = b; i < e; ++i) {
        if (!active[scene[i]]) continue;  // a converged scene: its u, r and err no longer change
        const T* ui = u + i * D;
        T a[3] = {0, 0, 0};
        for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
          const T* uj = u + (int64_t)c.col[q] * D;
          for (int d = 0; d < D; ++d) a[d] += val[(int64_t)q * D + d] * uj[d];
        }
        T gu = a[0], ug = ui[0] * g[i * D];
        for (int d = 1; d < D; ++d) {
          gu += a[d];
          ug += ui[d] * g[i * D + d];
        }
        T div = ug - gu;
        if (pub) div = div - pub[i];
        const T Dv = dt * div;
        T ri = phi ? (phi[i] - T(1)) + Dv : Dv;
        ri = ri < T(0) ? T(0) : ri;
        if (nn && nn[i] < n_min) ri = T(0);
        r[i] = ri;
        ps[scene[i]] += (double)ri;
      }
    });
    any = false;
    for (int64_t s = 0; s < S; ++s) {
      if (!active[s]) continue;  // err[s] keeps the value of its last swept iteration (the same number)
      double tot = 0;
      for (int t = 0; t < used; ++t) tot += part[(size_t)t * S + s];
      err[s] = (T)tot / counts[s];
      active[s] = active[s] && (it < min_it || err[s] > tol) && (it < max_it);
      any = any || active[s];
      iters[s] += active[s];
    }
    if (!any) break;
    parallel_rows(N, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) p[i] = active[scene[i]] ? r[i] * inv[i] : T(0);
    });
    J.apply(p.data(), u, at, P, scene, active.data());
  }
}

std::vector<at::Tensor> jacobi(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_,
                               const at::Tensor& g_, const c10::optional<at::Tensor>& bptr_,
                               const c10::optional<at::Tensor>& bcol_, const c10::optional<at::Tensor>& bval_,
                               const c10::optional<at::Tensor>& vb_, const at::Tensor& u_, const at::Tensor& A_,
                               const at::Tensor& rho_, const at::Tensor& zeta_,
                               const c10::optional<at::Tensor>& p_init_, const c10::optional<at::Tensor>& phi_,
                               const c10::optional<at::Tensor>& nn_, int64_t n_min, double dt, double V0,
                               double A_ref, const at::Tensor& scene_, const at::Tensor& counts_, double tol,
                               int64_t min_it, int64_t max_it) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  const int D = (int)val.size(1);
  auto g = cont(g_, val);
  auto u = cont(u_, val).clone();
  auto A = cont(A_, val), rho = cont(rho_, val), zeta = cont(zeta_, val), counts = cont(counts_, val);
  auto scene = scene_.to(at::kLong).contiguous();
  auto at_ = at::empty({c.n, D}, val.options());
  auto P = at::empty({c.n}, val.options());
  at::Tensor vb, bval, p_init, phi, nn;
  Csr cb{nullptr, nullptr, c.n};
  if (vb_.has_value() && vb_->defined()) {
    TORCH_CHECK(bptr_.has_value() && bcol_.has_value() && bval_.has_value(), "torchsph_ext.jacobi: vb needs the wall CSR");
    cb = csr_of(*bptr_, *bcol_);
    bval = bval_->contiguous();
    vb = cont(*vb_, val);
  }
  if (p_init_.has_value() && p_init_->defined()) p_init = cont(*p_init_, val);
  if (phi_.has_value() && phi_->defined()) phi = cont(*phi_, val);
  if (nn_.has_value() && nn_->defined()) nn = nn_->to(at::kLong).contiguous();
  const int64_t S = counts.numel();
  auto iters = at::empty({S}, val.options().dtype(at::kLong));
  auto err = at::empty({S}, val.options());
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "jacobi", [&] {
    using T = scalar_t;
    (D == 2 ? jacobi_impl<2, T> : jacobi_impl<3, T>)(
        c, val.data_ptr<T>(), g.data_ptr<T>(), cb, vb.defined() ? bval.data_ptr<T>() : nullptr,
        vb.defined() ? vb.data_ptr<T>() : nullptr, u.data_ptr<T>(), at_.data_ptr<T>(), P.data_ptr<T>(),
        A.data_ptr<T>(), rho.data_ptr<T>(), zeta.data_ptr<T>(), p_init.defined() ? p_init.data_ptr<T>() : nullptr,
        phi.defined() ? phi.data_ptr<T>() : nullptr, nn.defined() ? nn.data_ptr<int64_t>() : nullptr, n_min, (T)dt,
        (T)V0, A_ref, scene.data_ptr<int64_t>(), counts.data_ptr<T>(), S, (T)tol, min_it, max_it,
        iters.data_ptr<int64_t>(), err.data_ptr<T>());
  });
  return {u, at_, P, iters, err};
}

// ---------------------------------------------------------------------------------------------- geometric passes
// sum_j V_j W_ij f_j  (N, F): torchsph.sph.interpolate
template <int D, typename T>
void interp_impl(Csr c, const T* xi, const T* xj, const T* f, int64_t F, PerRow<T> V, const Geom& geo, T* out) {
  const Spline<T> sp(geo.h, D);
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    std::vector<T> acc(F);
    T dx[3];
    for (int64_t i = b; i < e; ++i) {
      std::fill(acc.begin(), acc.end(), T(0));
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const int64_t j = c.col[q];
        const T r2 = displacement<D, T>(xi + i * D, xj + j * D, geo, dx);
        const T w = sp.value(std::sqrt(r2)) * V[j];
        for (int64_t k = 0; k < F; ++k) acc[k] += f[j * F + k] * w;
      }
      for (int64_t k = 0; k < F; ++k) out[i * F + k] = acc[k];
    }
  });
}

at::Tensor pair_interp(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& xi_, const at::Tensor& xj_,
                       const at::Tensor& f_, const at::Tensor& V_, double h, int64_t periodic,
                       c10::ArrayRef<double> box_len) {
  Csr c = csr_of(ptr, col);
  auto xi = xi_.contiguous();
  auto xj = cont(xj_, xi), V = cont(V_, xi);
  auto f = cont(f_, xi);
  const int D = (int)xi.size(1);
  const int64_t F = f.dim() > 1 ? f.numel() / f.size(0) : 1;
  auto out = at::empty({c.n, F}, xi.options());
  Geom geo = make_geom(h, periodic, box_len);
  AT_DISPATCH_FLOATING_TYPES(xi.scalar_type(), "pair_interp", [&] {
    using T = scalar_t;
    (D == 2 ? interp_impl<2, T> : interp_impl<3, T>)(c, xi.data_ptr<T>(), xj.data_ptr<T>(), f.data_ptr<T>(), F,
                                                     per_row<T>(V), geo, out.data_ptr<T>());
  });
  return out;
}

// L_i = sum_j (f_j - f_i) (x) val_ij  (N, F, D): torchsph.sph.gradient_diff; G_i = sum_j (-x_ij) (x) val_ij (N, D, D)
template <int D, typename T>
void gradient_impl(Csr c, const T* val, const T* xi, const T* xj, const T* fi, const T* fj, int64_t F, bool want_G,
                   const Geom& geo, T* L, T* G) {
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    std::vector<T> acc(F * D);
    T dx[3];
    for (int64_t i = b; i < e; ++i) {
      std::fill(acc.begin(), acc.end(), T(0));
      T gg[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
      const T* f0 = fi + i * F;
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const int64_t j = c.col[q];
        const T* v = val + (int64_t)q * D;
        const T* f1 = fj + j * F;
        for (int64_t k = 0; k < F; ++k) {
          const T df = f1[k] - f0[k];
          for (int d = 0; d < D; ++d) acc[k * D + d] += df * v[d];
        }
        if (want_G) {
          displacement<D, T>(xi + i * D, xj + j * D, geo, dx);
          for (int a = 0; a < D; ++a)
            for (int d = 0; d < D; ++d) gg[a * D + d] += (-dx[a]) * v[d];
        }
      }
      for (int64_t k = 0; k < F * D; ++k) L[i * F * D + k] = acc[k];
      if (want_G)
        for (int k = 0; k < D * D; ++k) G[i * D * D + k] = gg[k];
    }
  });
}

std::vector<at::Tensor> pair_gradient(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_,
                                      const at::Tensor& xi_, const at::Tensor& xj_, const at::Tensor& fi_,
                                      const at::Tensor& fj_, bool want_G, int64_t periodic,
                                      c10::ArrayRef<double> box_len) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto xi = cont(xi_, val), xj = cont(xj_, val), fi = cont(fi_, val), fj = cont(fj_, val);
  const int D = (int)val.size(1);
  const int64_t F = fi.numel() / (fi.size(0) ? fi.size(0) : 1);
  auto L = at::empty({c.n, F, D}, val.options());
  auto G = want_G ? at::empty({c.n, D, D}, val.options()) : at::empty({0}, val.options());
  Geom geo = make_geom(0.0, periodic, box_len);
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "pair_gradient", [&] {
    using T = scalar_t;
    (D == 2 ? gradient_impl<2, T> : gradient_impl<3, T>)(c, val.data_ptr<T>(), xi.data_ptr<T>(), xj.data_ptr<T>(),
                                                         fi.data_ptr<T>(), fj.data_ptr<T>(), F, want_G, geo,
                                                         L.data_ptr<T>(), want_G ? G.data_ptr<T>() : nullptr);
  });
  return {L, G};
}

// The Laplacian sums of torchsph.sph, without their constant factor, with pair weights w_ij (mu_ij = (mu_i +
// mu_j)/2, mu_i, or 1) and den = r^2 + 0.01 h^2:
//   op 0 (Monaghan): sum_j w_ij ((v_i - v_j).x_ij / den) val_ij;  op 1 (Morris): sum_j w_ij (x_ij.val_ij / den)
//   (v_i - v_j); with want_T also T_i = sum_j w_ij val_ij (x) x_ij / den (N, D, D).
template <int D, typename T>
void laplacian_impl(Csr c, const T* val, const T* xi, const T* xj, const T* vi, const T* vj, const T* mui,
                    const T* muj, int op, bool want_T, const Geom& geo, T* out, T* To) {
  const T eh = (T)ETA2 * (T)geo.h * (T)geo.h;
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    T dx[3];
    for (int64_t i = b; i < e; ++i) {
      T a[3] = {0, 0, 0};
      T tt[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
      const T* v0 = vi + i * D;
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const int64_t j = c.col[q];
        const T* v = val + (int64_t)q * D;
        const T r2 = displacement<D, T>(xi + i * D, xj + j * D, geo, dx);
        const T w = muj ? T(0.5) * (mui[i] + muj[j]) : (mui ? mui[i] : T(1));
        const T den = r2 + eh;
        const T* v1 = vj + j * D;
        T dv[3];
        for (int d = 0; d < D; ++d) dv[d] = v0[d] - v1[d];
        if (op == 0) {
          T vx = dv[0] * dx[0];
          for (int d = 1; d < D; ++d) vx += dv[d] * dx[d];
          const T cc = w * vx / den;
          for (int d = 0; d < D; ++d) a[d] += cc * v[d];
        } else {
          T xg = dx[0] * v[0];
          for (int d = 1; d < D; ++d) xg += dx[d] * v[d];
          const T cc = w * xg / den;
          for (int d = 0; d < D; ++d) a[d] += cc * dv[d];
        }
        if (want_T) {
          const T cw = w / den;
          for (int p = 0; p < D; ++p)
            for (int d = 0; d < D; ++d) tt[p * D + d] += (cw * v[p]) * dx[d];
        }
      }
      for (int d = 0; d < D; ++d) out[i * D + d] = a[d];
      if (want_T)
        for (int k = 0; k < D * D; ++k) To[i * D * D + k] = tt[k];
    }
  });
}

std::vector<at::Tensor> pair_laplacian(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_,
                                       const at::Tensor& xi_, const at::Tensor& xj_, const at::Tensor& vi_,
                                       const at::Tensor& vj_, const c10::optional<at::Tensor>& mui_,
                                       const c10::optional<at::Tensor>& muj_, int64_t op, double h, int64_t periodic,
                                       c10::ArrayRef<double> box_len, bool want_T) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto xi = cont(xi_, val), xj = cont(xj_, val), vi = cont(vi_, val), vj = cont(vj_, val);
  at::Tensor mui, muj;
  if (mui_.has_value() && mui_->defined()) mui = cont(*mui_, val);
  if (muj_.has_value() && muj_->defined()) muj = cont(*muj_, val);
  TORCH_CHECK(!muj.defined() || mui.defined(), "torchsph_ext.pair_laplacian: mu_j needs mu_i");
  const int D = (int)val.size(1);
  auto out = at::empty({c.n, D}, val.options());
  auto To = want_T ? at::empty({c.n, D, D}, val.options()) : at::empty({0}, val.options());
  Geom geo = make_geom(h, periodic, box_len);
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "pair_laplacian", [&] {
    using T = scalar_t;
    (D == 2 ? laplacian_impl<2, T> : laplacian_impl<3, T>)(
        c, val.data_ptr<T>(), xi.data_ptr<T>(), xj.data_ptr<T>(), vi.data_ptr<T>(), vj.data_ptr<T>(),
        mui.defined() ? mui.data_ptr<T>() : nullptr, muj.defined() ? muj.data_ptr<T>() : nullptr, (int)op, want_T,
        geo, out.data_ptr<T>(), want_T ? To.data_ptr<T>() : nullptr);
  });
  return {out, To};
}

// Stress divergence over fluid pairs (N, D): form 0 sum_j (s_i + s_j).val_ij (eq. 25, symmetric), form 1
// sum_j (s_j - s_i).val_ij (difference); (s.g)_a = s_ab g_b. With R (artificial stress, Monaghan 2000) also
// sum_j (W_ij inv_wdp)^n (R_i + R_j).val_ij.
template <int D, typename T>
void stress_impl(Csr c, const T* val, const T* xi, const T* sg, int form, const T* R, T n, T inv_wdp,
                 const Geom& geo, T* out) {
  const Spline<T> sp(geo.h, D);
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    T dx[3];
    for (int64_t i = b; i < e; ++i) {
      T a[3] = {0, 0, 0};
      const T* si = sg + i * D * D;
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const int64_t j = c.col[q];
        const T* v = val + (int64_t)q * D;
        const T* sj = sg + j * D * D;
        for (int p = 0; p < D; ++p) {
          T s = T(0);
          for (int d = 0; d < D; ++d) {
            const T m = form == 0 ? si[p * D + d] + sj[p * D + d] : sj[p * D + d] - si[p * D + d];
            s = d == 0 ? m * v[d] : s + m * v[d];
          }
          a[p] += s;
        }
        if (R) {
          const T r2 = displacement<D, T>(xi + i * D, xi + j * D, geo, dx);
          const T f = std::pow(sp.value(std::sqrt(r2)) * inv_wdp, n);
          const T* Ri = R + i * D * D;
          const T* Rj = R + j * D * D;
          for (int p = 0; p < D; ++p) {
            T s = T(0);
            for (int d = 0; d < D; ++d) s += (Ri[p * D + d] + Rj[p * D + d]) * v[d];
            a[p] += f * s;
          }
        }
      }
      for (int d = 0; d < D; ++d) out[i * D + d] = a[d];
    }
  });
}

at::Tensor pair_stress_div(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_, const at::Tensor& xi_,
                           const at::Tensor& sigma_, int64_t form, const c10::optional<at::Tensor>& R_, double n,
                           double inv_wdp, double h, int64_t periodic, c10::ArrayRef<double> box_len) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto xi = cont(xi_, val), sigma = cont(sigma_, val);
  at::Tensor R;
  if (R_.has_value() && R_->defined()) R = cont(*R_, val);
  const int D = (int)val.size(1);
  auto out = at::empty({c.n, D}, val.options());
  Geom geo = make_geom(h, periodic, box_len);
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "pair_stress_div", [&] {
    using T = scalar_t;
    (D == 2 ? stress_impl<2, T> : stress_impl<3, T>)(c, val.data_ptr<T>(), xi.data_ptr<T>(), sigma.data_ptr<T>(),
                                                     (int)form, R.defined() ? R.data_ptr<T>() : nullptr, (T)n,
                                                     (T)inv_wdp, geo, out.data_ptr<T>());
  });
  return out;
}

// Phase fluxes of torchsph.mixture.phase_fluxes summed per target (N, K), with val_ij = V0 grad W_ij:
//   F_k,ij = dt_i (cf_i (a_k,i - a_k,j)(x_ij.val_ij)/den - (u_k,i + u_k,j).val_ij)
// mode 0: sum_j F;  mode 1: sum_j min(F, 0) (the limiter's outflow);  mode 2: sum_j min(theta_i, theta_j) F.
template <int D, typename T>
void flux_impl(Csr c, const T* val, const T* xi, const T* u, const T* al, int64_t K, PerRow<T> dt, PerRow<T> cf,
               const T* theta, int mode, const Geom& geo, T* out) {
  const T eh = (T)ETA2 * (T)geo.h * (T)geo.h;
  parallel_rows(c.n, [&](int64_t b, int64_t e) {
    std::vector<T> acc(K);
    T dx[3];
    for (int64_t i = b; i < e; ++i) {
      std::fill(acc.begin(), acc.end(), T(0));
      const T s = dt[i], cfi = cf[i];
      for (int32_t q = c.ptr[i]; q < c.ptr[i + 1]; ++q) {
        const int64_t j = c.col[q];
        const T* v = val + (int64_t)q * D;
        const T r2 = displacement<D, T>(xi + i * D, xi + j * D, geo, dx);
        T xg = dx[0] * v[0];
        for (int d = 1; d < D; ++d) xg += dx[d] * v[d];
        const T lw = xg / (r2 + eh);
        const T th = theta ? (theta[i] < theta[j] ? theta[i] : theta[j]) : T(1);
        for (int64_t k = 0; k < K; ++k) {
          const T* ui = u + (i * K + k) * D;
          const T* uj = u + (j * K + k) * D;
          T adv = (ui[0] + uj[0]) * v[0];
          for (int d = 1; d < D; ++d) adv += (ui[d] + uj[d]) * v[d];
          const T diff = (al[i * K + k] - al[j * K + k]) * lw;
          const T F = s * (cfi * diff - adv);
          acc[k] += mode == 1 ? (F < T(0) ? F : T(0)) : (mode == 2 ? F * th : F);
        }
      }
      for (int64_t k = 0; k < K; ++k) out[i * K + k] = acc[k];
    }
  });
}

at::Tensor phase_flux(const at::Tensor& ptr, const at::Tensor& col, const at::Tensor& val_, const at::Tensor& xi_,
                      const at::Tensor& u_, const at::Tensor& alpha_, const at::Tensor& dt_, const at::Tensor& cf_,
                      const c10::optional<at::Tensor>& theta_, int64_t mode, double h, int64_t periodic,
                      c10::ArrayRef<double> box_len) {
  Csr c = csr_of(ptr, col);
  auto val = val_.contiguous();
  auto xi = cont(xi_, val), u = cont(u_, val), alpha = cont(alpha_, val), dt = cont(dt_, val), cf = cont(cf_, val);
  at::Tensor theta;
  if (theta_.has_value() && theta_->defined()) theta = cont(*theta_, val);
  TORCH_CHECK(mode != 2 || theta.defined(), "torchsph_ext.phase_flux: mode 2 needs theta");
  const int D = (int)val.size(1);
  const int64_t K = alpha.size(1);
  auto out = at::empty({c.n, K}, val.options());
  Geom geo = make_geom(h, periodic, box_len);
  AT_DISPATCH_FLOATING_TYPES(val.scalar_type(), "phase_flux", [&] {
    using T = scalar_t;
    (D == 2 ? flux_impl<2, T> : flux_impl<3, T>)(c, val.data_ptr<T>(), xi.data_ptr<T>(), u.data_ptr<T>(),
                                                 alpha.data_ptr<T>(), K, per_row<T>(dt), per_row<T>(cf),
                                                 theta.defined() ? theta.data_ptr<T>() : nullptr, (int)mode, geo,
                                                 out.data_ptr<T>());
  });
  return out;
}

// ---------------------------------------------------------------------------------------------- stability figures
// The per-particle part of torchsph.stability.StabilityMonitor._check_step in one pass: per scene (S, 7) float64
// [non-finite particles, max |v_k|, max distance outside the domain, E = E_kin + E_pot, max tr C, min alpha,
// max alpha], the momentum (S, D), and the unwrapped positions x_u + wrap(x - x_old). E_kin = sum V0 sum_k
// 1/2 alpha_k rho_k |v_k|^2, E_pot = -sum m g.x_u with m = V0 sum_k alpha_k rho_k. Per-particle terms in the
// state's dtype, sums in float64 (per thread, added in thread order).
template <int D, typename T>
void figures_impl(int64_t N, int64_t K, const T* x, const T* xo, const double* xu, const T* vp, const T* al,
                  const T* C, const int64_t* sc, const T* rho0, const double* g, const T* dmin, const T* dmax, T V0,
                  int64_t S, const Geom& geo, double* xun, double* red, double* mom) {
  constexpr int R = 7;
  const int nt = threads_for(N);
  std::vector<double> part((size_t)nt * S * (R + D));
  int used = 1;
  for (int t = 0; t < nt; ++t)
    for (int64_t s = 0; s < S; ++s) {
      double* q = part.data() + ((size_t)t * S + s) * (R + D);
      q[0] = 0; q[1] = 0; q[2] = -INFINITY; q[3] = 0; q[4] = 0; q[5] = INFINITY; q[6] = -INFINITY;
      for (int d = 0; d < D; ++d) q[R + d] = 0;
    }
  const T hV0 = (T)(0.5 * (double)V0);
  parallel(nt, [&](int t, int ntt) {
    if (t == 0) used = ntt;
    int64_t b, e;
    block_of(N, t, ntt, b, e);
    for (int64_t i = b; i < e; ++i) {
      const int64_t s = sc[i];
      double* q = part.data() + ((size_t)t * S + s) * (R + D);
      bool fin = true;
      for (int d = 0; d < D; ++d) fin = fin && std::isfinite(x[i * D + d]);
      for (int64_t k = 0; k < K * D; ++k) fin = fin && std::isfinite(vp[i * K * D + k]);
      for (int64_t k = 0; k < K; ++k) fin = fin && std::isfinite(al[i * K + k]);
      for (int k = 0; k < D * D; ++k) fin = fin && std::isfinite(C[i * D * D + k]);
      if (!fin) q[0] += 1.0;
      T vmax = T(0), m = T(0), ke = T(0), amin = T(0), amax = T(0);
      T pm[3] = {0, 0, 0};
      for (int64_t k = 0; k < K; ++k) {
        const T* v = vp + (i * K + k) * D;
        T vv = v[0] * v[0];
        for (int d = 1; d < D; ++d) vv += v[d] * v[d];
        const T sp = std::sqrt(vv);
        vmax = k == 0 ? sp : (sp > vmax || sp != sp ? sp : vmax);
        const T a = al[i * K + k], rk = rho0[s * K + k];
        m = k == 0 ? a * rk : m + a * rk;
        const T ek = hV0 * a * rk * vv;
        ke = k == 0 ? ek : ke + ek;
        for (int d = 0; d < D; ++d) pm[d] += V0 * (a * rk) * v[d];
        amin = k == 0 ? a : (a < amin ? a : amin);
        amax = k == 0 ? a : (a > amax ? a : amax);
      }
      if ((double)vmax > q[1] || vmax != vmax) q[1] = (double)vmax;
      T out = T(0);
      for (int d = 0; d < D; ++d) {
        const T lo = dmin[s * D + d] - x[i * D + d], hi = x[i * D + d] - dmax[s * D + d];
        const T o = lo > hi ? lo : hi;
        out = d == 0 ? o : (o > out ? o : out);
      }
      if ((double)out > q[2]) q[2] = (double)out;
      double gx = 0;
      for (int d = 0; d < D; ++d) {
        double dx = (double)(x[i * D + d] - xo[i * D + d]);
        if (geo.periodic & (1 << d)) dx = dx - geo.len[d] * std::nearbyint(dx / geo.len[d]);
        const double u = xu[i * D + d] + dx;
        xun[i * D + d] = u;
        gx = d == 0 ? g[s * D] * u : gx + g[s * D + d] * u;
      }
      q[3] += (double)ke + (-((double)(V0 * m) * gx));
      T tr = C[i * D * D];
      for (int d = 1; d < D; ++d) tr += C[i * D * D + d * D + d];
      if ((double)tr > q[4]) q[4] = (double)tr;
      if ((double)amin < q[5]) q[5] = (double)amin;
      if ((double)amax > q[6]) q[6] = (double)amax;
      for (int d = 0; d < D; ++d) q[R + d] += (double)pm[d];
    }
  });
  for (int64_t s = 0; s < S; ++s) {
    double* o = red + s * R;
    o[0] = 0; o[1] = 0; o[2] = -INFINITY; o[3] = 0; o[4] = 0; o[5] = INFINITY; o[6] = -INFINITY;
    for (int d = 0; d < D; ++d) mom[s * D + d] = 0;
    for (int t = 0; t < used; ++t) {
      const double* q = part.data() + ((size_t)t * S + s) * (R + D);
      o[0] += q[0];
      o[1] = q[1] > o[1] || q[1] != q[1] ? q[1] : o[1];
      o[2] = q[2] > o[2] ? q[2] : o[2];
      o[3] += q[3];
      o[4] = q[4] > o[4] ? q[4] : o[4];
      o[5] = q[5] < o[5] ? q[5] : o[5];
      o[6] = q[6] > o[6] ? q[6] : o[6];
      for (int d = 0; d < D; ++d) mom[s * D + d] += q[R + d];
    }
  }
}

std::vector<at::Tensor> stability_figures(const at::Tensor& x_, const at::Tensor& x_old_, const at::Tensor& x_u_,
                                          const at::Tensor& v_phase_, const at::Tensor& alpha_, const at::Tensor& C_,
                                          const at::Tensor& scene_, const at::Tensor& rho0_, const at::Tensor& g_,
                                          const at::Tensor& dmin_, const at::Tensor& dmax_, double V0,
                                          int64_t num_scenes, int64_t periodic, c10::ArrayRef<double> box_len) {
  check_cpu(x_, "x");
  auto x = x_.contiguous();
  auto xo = cont(x_old_, x), vp = cont(v_phase_, x), al = cont(alpha_, x), C = cont(C_, x);
  auto rho0 = cont(rho0_, x), dmin = cont(dmin_, x), dmax = cont(dmax_, x);
  auto xu = x_u_.to(at::kDouble).contiguous();
  auto g = g_.to(at::kDouble).contiguous();
  auto scene = scene_.to(at::kLong).contiguous();
  const int64_t N = x.size(0), D = x.size(1), K = al.size(1), S = num_scenes;
  TORCH_CHECK(D == 2 || D == 3, "torchsph_ext.stability_figures: D must be 2 or 3");
  auto dopt = x.options().dtype(at::kDouble);
  auto xun = at::empty({N, D}, dopt);
  auto red = at::empty({S, 7}, dopt);
  auto mom = at::empty({S, D}, dopt);
  Geom geo = make_geom(0.0, periodic, box_len);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "stability_figures", [&] {
    using T = scalar_t;
    (D == 2 ? figures_impl<2, T> : figures_impl<3, T>)(
        N, K, x.data_ptr<T>(), xo.data_ptr<T>(), xu.data_ptr<double>(), vp.data_ptr<T>(), al.data_ptr<T>(),
        C.data_ptr<T>(), scene.data_ptr<int64_t>(), rho0.data_ptr<T>(), g.data_ptr<double>(), dmin.data_ptr<T>(),
        dmax.data_ptr<T>(), (T)V0, S, geo, xun.data_ptr<double>(), red.data_ptr<double>(), mom.data_ptr<double>());
  });
  return {xun, red, mom};
}

}  // namespace
}  // namespace torchsph_ext

TORCH_LIBRARY_IMPL(torchsph_ext, CPU, m) {
  m.impl("csr_matvec", &torchsph_ext::csr_matvec);
  m.impl("csr_vdot", &torchsph_ext::csr_vdot);
  m.impl("csr_factor", &torchsph_ext::csr_factor);
  m.impl("jacobi", &torchsph_ext::jacobi);
  m.impl("pair_interp", &torchsph_ext::pair_interp);
  m.impl("pair_gradient", &torchsph_ext::pair_gradient);
  m.impl("pair_laplacian", &torchsph_ext::pair_laplacian);
  m.impl("pair_stress_div", &torchsph_ext::pair_stress_div);
  m.impl("phase_flux", &torchsph_ext::phase_flux);
  m.impl("stability_figures", &torchsph_ext::stability_figures);
}
