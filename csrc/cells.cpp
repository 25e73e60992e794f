// torchsph fused pair passes: the step's cell list and pair CSR (torchsph_ext::cell_pairs), the op schemas.
//
// cell_pairs sorts fluid and wall particles by (scene, cell) with a counting sort, then loops over the fluid
// particles (rows in their original order) and, for each row of neighbouring cells, over one contiguous range
// of the sorted particles. Pairs within h (i != j, same scene) go to two int32 CSR matrices, fluid-fluid and
// fluid-wall, with the stored values V_j grad W_ij (the only per-pair numbers kept: every later pass reads
// them); the same loop sums the volume ratio phi (eq. 15), the neighbour counts and g = sum_j V_j grad W_ij.
#include <Python.h>

#include "common.h"

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <memory>

namespace torchsph_ext {
namespace {

//: largest cells-per-h accepted (scan ranges per particle grow as (2k + 1)^(D - 1))
constexpr int MAX_K = 3;

struct Grid {
  int D = 2;
  int64_t S = 1;
  int64_t n[3] = {1, 1, 1};  // cells per axis
  double lo[3] = {0, 0, 0};
  double cw[3] = {1, 1, 1};  // cell widths
  int reach[3] = {1, 1, 1};  // cells scanned on each side
  int periodic = 0;

  int64_t keys() const {
    int64_t k = S;
    for (int d = 0; d < D; ++d) k *= n[d];
    return k;
  }
  // cell coordinate of position component v on axis d
  inline int64_t coord(double v, int d) const {
    double u = std::floor((v - lo[d]) / cw[d]);
    if (periodic & (1 << d)) {
      double m = std::fmod(u, (double)n[d]);
      if (m < 0) m += (double)n[d];
      return (int64_t)m;
    }
    if (u < 0) return 0;
    if (u >= (double)n[d]) return n[d] - 1;
    return (int64_t)u;
  }
  inline int64_t key(int64_t s, const int64_t* c) const {
    int64_t k = s;
    for (int d = D - 1; d >= 0; --d) k = k * n[d] + c[d];
    return k;
  }
};

// The grid of a batch: cells of about h/k (slightly wider, so round-off never hides a pair one cell further),
// doubled in width until the (scene, cell) keys number at most `limit`; periodic axes tile their box exactly.
template <typename T>
Grid make_grid(const T* x, int64_t N, const T* bx, int64_t M, const uint8_t* active, int D, int64_t S, double h,
               int k, c10::ArrayRef<double> box_lo, c10::ArrayRef<double> box_len, int periodic, int64_t limit) {
  Grid g;
  g.D = D;
  g.S = S < 1 ? 1 : S;
  g.periodic = periodic;
  double mn[3] = {0, 0, 0}, mx[3] = {0, 0, 0};
  bool any = false;
  auto see = [&](const T* p) {
    for (int d = 0; d < D; ++d) {
      const double v = (double)p[d];
      if (!any || v < mn[d]) mn[d] = v;
      if (!any || v > mx[d]) mx[d] = v;
    }
    any = true;
  };
  for (int64_t i = 0; i < N; ++i)
    if (!active || active[i]) see(x + i * D);
  for (int64_t i = 0; i < M; ++i) see(bx + i * D);
  double base = h * (1.0 + 1e-5) / k;
  for (int tries = 0; tries < 64; ++tries) {
    for (int d = 0; d < D; ++d) {
      if (periodic & (1 << d)) {
        const double L = box_len[d];
        int64_t n = (int64_t)std::floor(L / base);
        g.n[d] = n < 1 ? 1 : n;
        g.cw[d] = L / (double)g.n[d];
        g.lo[d] = box_lo[d];
      } else {
        g.lo[d] = mn[d];
        g.cw[d] = base;
        const double span = (mx[d] - mn[d]) / base;
        g.n[d] = (int64_t)std::floor(span < 0 ? 0 : span) + 1;
      }
      g.reach[d] = (int)std::ceil(h / g.cw[d] + 1e-6);
    }
    // guard the key arithmetic against overflow before comparing with the limit
    double kd = (double)g.S;
    for (int d = 0; d < D; ++d) kd *= (double)g.n[d];
    if (kd <= (double)limit) break;
    base *= 2.0;
  }
  return g;
}

// Counting sort of points by key: slot -> point (order), cell start offsets (keys + 1), sorted positions.
template <typename T>
void sort_points(const Grid& g, const T* x, const int64_t* scene, int64_t n, const uint8_t* active,
                 std::vector<int32_t>& order, std::vector<int32_t>& start, std::vector<T>& xs) {
  const int D = g.D;
  const int64_t K = g.keys();
  start.assign(K + 1, 0);
  std::vector<int64_t> key(n);
  int64_t kept = 0;
  for (int64_t i = 0; i < n; ++i) {
    if (active && !active[i]) {
      key[i] = -1;
      continue;
    }
    int64_t c[3];
    for (int d = 0; d < D; ++d) c[d] = g.coord((double)x[i * D + d], d);
    int64_t s = scene[i];
    TORCH_CHECK(s >= 0 && s < g.S, "torchsph_ext.cell_pairs: scene id ", s, " outside [0, ", g.S, ")");
    key[i] = g.key(s, c);
    start[key[i] + 1] += 1;
    ++kept;
  }
  for (int64_t c = 0; c < K; ++c) start[c + 1] += start[c];
  std::vector<int32_t> fill(start.begin(), start.end() - 1);
  order.resize(kept);
  xs.resize(kept * D);
  for (int64_t i = 0; i < n; ++i) {
    if (key[i] < 0) continue;
    const int32_t s = fill[key[i]]++;
    order[s] = (int32_t)i;
    for (int d = 0; d < D; ++d) xs[(int64_t)s * D + d] = x[i * D + d];
  }
}

// The slot ranges [beg, end) of the sorted points in the cells that can hold neighbours of a point in cell c of
// scene s: one range per row of cells along x (two where a periodic x wraps). Returns how many.
inline int cell_ranges(const Grid& g, const std::vector<int32_t>& start, int64_t s, const int64_t* c, int32_t* beg,
                       int32_t* end) {
  const int D = g.D;
  // offsets along y and z (each a list of cell coordinates, unique)
  int64_t ys[2 * MAX_K + 1], zs[2 * MAX_K + 1];
  int ny = 0, nz = 0;
  auto axis = [&](int d, int64_t* out, int& cnt) {
    cnt = 0;
    const int r = g.reach[d];
    const bool per = g.periodic & (1 << d);
    if (per && g.n[d] < 2 * r + 1) {
      for (int64_t v = 0; v < g.n[d]; ++v) out[cnt++] = v;
      return;
    }
    for (int64_t o = -r; o <= r; ++o) {
      int64_t v = c[d] + o;
      if (per) {
        v = v < 0 ? v + g.n[d] : (v >= g.n[d] ? v - g.n[d] : v);
      } else if (v < 0 || v >= g.n[d]) {
        continue;
      }
      out[cnt++] = v;
    }
  };
  if (D >= 2) axis(1, ys, ny); else { ys[0] = 0; ny = 1; }
  if (D >= 3) axis(2, zs, nz); else { zs[0] = 0; nz = 1; }
  // x ranges
  int64_t xa[2], xb[2];
  int nx = 0;
  {
    const int r = g.reach[0];
    const int64_t n0 = g.n[0];
    const bool per = g.periodic & 1;
    int64_t lo = c[0] - r, hi = c[0] + r;
    if (per && n0 < 2 * r + 1) {
      xa[0] = 0; xb[0] = n0 - 1; nx = 1;
    } else if (per && lo < 0) {
      xa[0] = lo + n0; xb[0] = n0 - 1; xa[1] = 0; xb[1] = hi; nx = 2;
    } else if (per && hi >= n0) {
      xa[0] = lo; xb[0] = n0 - 1; xa[1] = 0; xb[1] = hi - n0; nx = 2;
    } else {
      xa[0] = lo < 0 ? 0 : lo; xb[0] = hi >= n0 ? n0 - 1 : hi; nx = 1;
    }
  }
  int m = 0;
  int64_t cc[3];
  for (int iz = 0; iz < nz; ++iz)
    for (int iy = 0; iy < ny; ++iy)
      for (int ix = 0; ix < nx; ++ix) {
        cc[1] = ys[iy];
        cc[2] = zs[iz];
        cc[0] = xa[ix];
        const int64_t k0 = g.key(s, cc);
        const int64_t k1 = k0 + (xb[ix] - xa[ix]);
        const int32_t b = start[k0], e = start[k1 + 1];
        if (e > b) {
          beg[m] = b;
          end[m] = e;
          ++m;
        }
      }
  return m;
}

// A thread's growing pair buffer (columns and D values per pair), uninitialised storage.
template <typename T>
struct Buf {
  std::unique_ptr<int32_t[]> col;
  std::unique_ptr<T[]> val;
  size_t n = 0, cap = 0;
  int D = 2;
  void init(size_t c, int dim) {
    D = dim;
    cap = c < 64 ? 64 : c;
    col.reset(new int32_t[cap]);
    val.reset(new T[cap * D]);
  }
  inline void ensure(size_t more) {
    if (n + more <= cap) return;
    size_t c = 2 * cap;
    if (c < n + more) c = n + more;
    std::unique_ptr<int32_t[]> nc(new int32_t[c]);
    std::unique_ptr<T[]> nv(new T[c * D]);
    std::copy(col.get(), col.get() + n, nc.get());
    std::copy(val.get(), val.get() + n * D, nv.get());
    col = std::move(nc);
    val = std::move(nv);
    cap = c;
  }
};

// The pairs of target x_i among sorted points xs in the slot ranges [rb, re): those within h (self slot skipped)
// go to buf with val = V_j (dW/dr / r) x_ij; returns their number and adds V_j W_ij to phi and val to acc.
// V: per-slot source volumes (walls), or nullptr for the constant V0.
template <int D, typename T>
inline int32_t scan_rows(const T* xi, const T* xs, const int32_t* order, const T* V, int32_t self_slot,
                         const int32_t* rb, const int32_t* re, int m, const Geom& geo, T h2, const Spline<T>& sp,
                         T V0, Buf<T>& buf, T& phi, T* acc) {
  size_t cand = 0;
  for (int q = 0; q < m; ++q) cand += (size_t)(re[q] - rb[q]);
  buf.ensure(cand);
  int32_t* oc = buf.col.get() + buf.n;
  T* ov = buf.val.get() + buf.n * D;
  int32_t k = 0;
  T dx[3];
  const bool per = geo.periodic != 0;
  for (int q = 0; q < m; ++q)
    for (int32_t u = rb[q]; u < re[q]; ++u) {
      if (u == self_slot) continue;
      const T* xj = xs + (int64_t)u * D;
      T r2;
      if (per) {
        r2 = displacement<D, T>(xi, xj, geo, dx);
      } else {
        dx[0] = xi[0] - xj[0];
        r2 = dx[0] * dx[0];
        for (int d = 1; d < D; ++d) {
          dx[d] = xi[d] - xj[d];
          r2 = r2 + dx[d] * dx[d];
        }
      }
      if (!(r2 < h2)) continue;
      T w, sc;
      sp.eval(std::sqrt(r2), w, sc);
      const T Vj = V ? V[u] : V0;
      phi += Vj * w;
      oc[k] = order[u];
      for (int d = 0; d < D; ++d) {
        const T v = Vj * (sc * dx[d]);
        ov[(int64_t)k * D + d] = v;
        acc[d] += v;
      }
      ++k;
    }
  buf.n += k;
  return k;
}

template <int D, typename T>
std::vector<at::Tensor> build(const at::Tensor& x, const at::Tensor& scene, const at::Tensor& bx,
                              const at::Tensor& bscene, const at::Tensor& bvol, const uint8_t* active, double h,
                              double V0, int64_t S, c10::ArrayRef<double> box_lo, c10::ArrayRef<double> box_len,
                              int periodic, int k) {
  const int64_t N = x.size(0), M = bx.size(0);
  const T* px = x.data_ptr<T>();
  const T* pb = M ? bx.data_ptr<T>() : nullptr;
  const int64_t* psc = scene.data_ptr<int64_t>();
  const int64_t* pbs = M ? bscene.data_ptr<int64_t>() : nullptr;
  const T* pV = M ? bvol.data_ptr<T>() : nullptr;
  const int64_t limit = 4 * (N + M) + 4096;
  static const bool timing = std::getenv("TORCHSPH_EXT_TIMING") != nullptr;  // development: phase times
  auto now = [] { return std::chrono::steady_clock::now(); };
  auto t0 = now();
  Grid g = make_grid<T>(px, N, pb, M, active, D, S, h, k, box_lo, box_len, periodic, limit);
  Geom geo;
  geo.h = h;
  geo.periodic = periodic;
  for (int d = 0; d < D; ++d) geo.len[d] = (periodic & (1 << d)) ? box_len[d] : 0.0;

  std::vector<int32_t> ford, fstart, word, wstart;
  std::vector<T> fxs, wxs;
  sort_points<T>(g, px, psc, N, active, ford, fstart, fxs);
  sort_points<T>(g, pb, pbs, M, nullptr, word, wstart, wxs);
  auto t1 = now();
  std::vector<T> wvs(word.size());
  for (size_t s = 0; s < word.size(); ++s) wvs[s] = pV[word[s]];

  auto opt = x.options();
  auto phi = at::empty({N}, opt);
  auto gF = at::empty({N, D}, opt);
  auto gB = at::empty({N, D}, opt);
  auto nn = at::empty({N}, opt.dtype(at::kLong));
  std::vector<int32_t> cnt_f(N), cnt_b(N);
  T* pphi = phi.data_ptr<T>();
  T* pgF = gF.data_ptr<T>();
  T* pgB = gB.data_ptr<T>();
  int64_t* pnn = nn.data_ptr<int64_t>();

  const Spline<T> sp(h, D);
  const T h2 = (T)h * (T)h;
  const T tV0 = (T)V0;
  const T self = (T)(V0 * kernel_norm(h, D));  // V0 W(0), as torchsph.pairs (a float64 product)
  const int nt = threads_for(N);
  std::vector<Buf<T>> lf(nt), lb(nt);
  std::vector<int64_t> blk(nt + 1, N);
  int used = 1;
  // the sorted slot of each fluid particle (its own slot is skipped: no self pairs)
  std::vector<int32_t> slot(N, -1);
  for (size_t u = 0; u < ford.size(); ++u) slot[ford[u]] = (int32_t)u;

  parallel(nt, [&](int t, int ntt) {
    int64_t b, e;
    block_of(N, t, ntt, b, e);
    blk[t] = b;
    if (t == 0) used = ntt;
    Buf<T>& bf = lf[t];
    Buf<T>& bb = lb[t];
    bf.init((size_t)(e - b) * 16, D);
    bb.init(M ? (size_t)(e - b) * 4 : 0, D);
    int32_t rb[2 * (2 * MAX_K + 1) * (2 * MAX_K + 1)], re[2 * (2 * MAX_K + 1) * (2 * MAX_K + 1)];
    for (int64_t i = b; i < e; ++i) {
      T phf = 0, phb = 0;
      T af[3] = {0, 0, 0}, ab[3] = {0, 0, 0};
      int32_t nf = 0, nb = 0;
      if (!active || active[i]) {
        const T* xi = px + i * D;
        int64_t c[3];
        for (int d = 0; d < D; ++d) c[d] = g.coord((double)xi[d], d);
        const int64_t s = psc[i];
        int m = cell_ranges(g, fstart, s, c, rb, re);
        nf = scan_rows<D, T>(xi, fxs.data(), ford.data(), nullptr, slot[i], rb, re, m, geo, h2, sp, tV0, bf, phf, af);
        if (M) {
          m = cell_ranges(g, wstart, s, c, rb, re);
          nb = scan_rows<D, T>(xi, wxs.data(), word.data(), wvs.data(), -1, rb, re, m, geo, h2, sp, tV0, bb, phb, ab);
        }
      }
      cnt_f[i] = nf;
      cnt_b[i] = nb;
      pnn[i] = (int64_t)nf + nb;
      pphi[i] = (self + phf) + phb;
      for (int d = 0; d < D; ++d) {
        pgF[i * D + d] = af[d];
        pgB[i * D + d] = ab[d];
      }
    }
  });
  blk[used] = N;
  auto t2 = now();

  auto ptr_f = at::empty({N + 1}, opt.dtype(at::kInt));
  auto ptr_b = at::empty({N + 1}, opt.dtype(at::kInt));
  int32_t* pf = ptr_f.data_ptr<int32_t>();
  int32_t* pbp = ptr_b.data_ptr<int32_t>();
  int64_t tf = 0, tb = 0;
  pf[0] = 0;
  pbp[0] = 0;
  for (int64_t i = 0; i < N; ++i) {
    tf += cnt_f[i];
    tb += cnt_b[i];
    TORCH_CHECK(tf < INT32_MAX && tb < INT32_MAX, "torchsph_ext.cell_pairs: more than 2^31 pairs");
    pf[i + 1] = (int32_t)tf;
    pbp[i + 1] = (int32_t)tb;
  }
  auto col_f = at::empty({tf}, opt.dtype(at::kInt));
  auto val_f = at::empty({tf, D}, opt);
  auto col_b = at::empty({tb}, opt.dtype(at::kInt));
  auto val_b = at::empty({tb, D}, opt);
  int32_t* ocf = col_f.data_ptr<int32_t>();
  int32_t* ocb = col_b.data_ptr<int32_t>();
  T* ovf = val_f.data_ptr<T>();
  T* ovb = val_b.data_ptr<T>();
  parallel(used, [&](int t0, int ntt) {
    for (int t = t0; t < used; t += ntt) {
      const int64_t of = pf[blk[t]], ob = pbp[blk[t]];
      std::copy(lf[t].col.get(), lf[t].col.get() + lf[t].n, ocf + of);
      std::copy(lf[t].val.get(), lf[t].val.get() + lf[t].n * D, ovf + of * D);
      std::copy(lb[t].col.get(), lb[t].col.get() + lb[t].n, ocb + ob);
      std::copy(lb[t].val.get(), lb[t].val.get() + lb[t].n * D, ovb + ob * D);
    }
  });
  if (timing) {
    auto t3 = now();
    auto us = [](auto a, auto b) { return std::chrono::duration<double, std::micro>(b - a).count(); };
    std::fprintf(stderr, "cell_pairs: keys %lld, sort %.0f us, scan %.0f us, copy %.0f us\n", (long long)g.keys(),
                 us(t0, t1), us(t1, t2), us(t2, t3));
  }
  return {ptr_f, col_f, val_f, ptr_b, col_b, val_b, phi, nn, gF, gB};
}

std::vector<at::Tensor> cell_pairs(const at::Tensor& x_, const at::Tensor& scene_, const at::Tensor& bx_,
                                   const at::Tensor& bscene_, const at::Tensor& bvol_,
                                   const c10::optional<at::Tensor>& active_, double h, double V0,
                                   int64_t num_scenes, c10::ArrayRef<double> box_lo, c10::ArrayRef<double> box_len,
                                   int64_t periodic, int64_t cells_per_h) {
  check_cpu(x_, "x");
  TORCH_CHECK(x_.dim() == 2 && (x_.size(1) == 2 || x_.size(1) == 3), "torchsph_ext.cell_pairs: x must be (N, 2|3)");
  TORCH_CHECK(bx_.dim() == 2 && (bx_.size(0) == 0 || bx_.size(1) == x_.size(1)),
              "torchsph_ext.cell_pairs: bx must be (M, D)");
  TORCH_CHECK(h > 0, "torchsph_ext.cell_pairs: h must be > 0");
  TORCH_CHECK(cells_per_h >= 1 && cells_per_h <= MAX_K, "torchsph_ext.cell_pairs: cells_per_h must be in [1, ",
              MAX_K, "]");
  const int D = (int)x_.size(1);
  for (int d = 0; d < D; ++d)
    if (periodic & (1 << d))
      TORCH_CHECK((int64_t)box_len.size() > d && box_len[d] >= 2 * h,
                  "torchsph_ext.cell_pairs: a periodic axis needs a box of at least 2 h");
  auto x = x_.contiguous();
  auto bx = bx_.to(x.scalar_type()).contiguous();
  auto bvol = bvol_.to(x.scalar_type()).contiguous();
  auto scene = scene_.to(at::kLong).contiguous();
  auto bscene = bscene_.to(at::kLong).contiguous();
  TORCH_CHECK(scene.numel() == x.size(0) && bscene.numel() == bx.size(0) && bvol.numel() == bx.size(0),
              "torchsph_ext.cell_pairs: scene ids and volumes must match the particles");
  at::Tensor active;
  const uint8_t* pa = nullptr;
  if (active_.has_value() && active_->defined()) {
    active = active_->to(at::kBool).contiguous();
    TORCH_CHECK(active.numel() == x.size(0), "torchsph_ext.cell_pairs: active must be (N,)");
    pa = reinterpret_cast<const uint8_t*>(active.data_ptr<bool>());
  }
  std::vector<at::Tensor> out;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "cell_pairs", [&] {
    if (D == 2)
      out = build<2, scalar_t>(x, scene, bx, bscene, bvol, pa, h, V0, num_scenes, box_lo, box_len, (int)periodic,
                               (int)cells_per_h);
    else
      out = build<3, scalar_t>(x, scene, bx, bscene, bvol, pa, h, V0, num_scenes, box_lo, box_len, (int)periodic,
                               (int)cells_per_h);
  });
  return out;
}

}  // namespace
}  // namespace torchsph_ext

TORCH_LIBRARY(torchsph_ext, m) {
  m.def(
      "cell_pairs(Tensor x, Tensor scene, Tensor bx, Tensor bscene, Tensor bvol, Tensor? active, float h, float V0, "
      "int num_scenes, float[] box_lo, float[] box_len, int periodic, int cells_per_h) -> Tensor[]");
  m.def("csr_matvec(Tensor ptr, Tensor col, Tensor val, Tensor p) -> Tensor");
  m.def("csr_vdot(Tensor ptr, Tensor col, Tensor val, Tensor u) -> Tensor");
  m.def("csr_factor(Tensor ptr, Tensor col, Tensor val, Tensor g, Tensor rho, Tensor zeta, float V0) -> Tensor");
  m.def(
      "jacobi(Tensor ptr, Tensor col, Tensor val, Tensor g, Tensor? bptr, Tensor? bcol, Tensor? bval, Tensor? vb, "
      "Tensor u, Tensor A, Tensor rho, Tensor zeta, Tensor? p_init, Tensor? phi, Tensor? nn, int n_min, float dt, "
      "float V0, float A_ref, Tensor scene, Tensor counts, float tol, int min_it, int max_it) -> Tensor[]");
  m.def(
      "pair_interp(Tensor ptr, Tensor col, Tensor xi, Tensor xj, Tensor f, Tensor V, float h, int periodic, "
      "float[] box_len) -> Tensor");
  m.def(
      "pair_gradient(Tensor ptr, Tensor col, Tensor val, Tensor xi, Tensor xj, Tensor fi, Tensor fj, bool want_G, "
      "int periodic, float[] box_len) -> Tensor[]");
  m.def(
      "pair_laplacian(Tensor ptr, Tensor col, Tensor val, Tensor xi, Tensor xj, Tensor vi, Tensor vj, Tensor? mu_i, "
      "Tensor? mu_j, int op, float h, int periodic, float[] box_len, bool want_T) -> Tensor[]");
  m.def(
      "pair_stress_div(Tensor ptr, Tensor col, Tensor val, Tensor xi, Tensor sigma, int form, Tensor? R, float n, "
      "float inv_wdp, float h, int periodic, float[] box_len) -> Tensor");
  m.def(
      "phase_flux(Tensor ptr, Tensor col, Tensor val, Tensor xi, Tensor u, Tensor alpha, Tensor dt, Tensor cf, "
      "Tensor? theta, int mode, float h, int periodic, float[] box_len) -> Tensor");
  m.def(
      "stability_figures(Tensor x, Tensor x_old, Tensor x_u, Tensor v_phase, Tensor alpha, Tensor C, Tensor scene, "
      "Tensor rho0, Tensor g, Tensor dmin, Tensor dmax, float V0, int num_scenes, int periodic, float[] box_len) "
      "-> Tensor[]");
}

TORCH_LIBRARY_IMPL(torchsph_ext, CPU, m) { m.impl("cell_pairs", &torchsph_ext::cell_pairs); }

// `import torchsph._ext._C` loads this library, which registers the ops above (torch.ops.torchsph_ext.*).
extern "C" PyObject* PyInit__C(void) {
  static struct PyModuleDef def = {PyModuleDef_HEAD_INIT, "_C", "torchsph fused pair passes (C++/OpenMP)", -1,
                                   nullptr};
  return PyModule_Create(&def);
}
