// The normal equations JᵀWJ, JᵀWe of the local hybrid tracker's stacked system (Eq. 4.8, 2.81),
// accumulated from the twist Jacobians' sparse rows without building the dense (B, M, D) Jacobian.
//
// Video rows (Eq. 4.4 with the pose Jacobian of Eq. 2.58): a matched posed point p with line
// direction n has the 3 rows of −n̂ J_p, whose columns are −n̂ (root translation), n̂ p̂ (root
// rotation) and (ω_i × (p − q_i)) × n for a DoF i that moves the point's bone (ancestor[j][i]),
// 0 for the others: the columns of KinematicChain.line_jacobian. Each of the 3 rows has the
// point's weight w.
//
// Sensor rows (Eq. 4.26–4.28): a sensor with tracking orientation R = R_TB R_BS has 9 rows, 3
// per column r_c of R: ∂e/∂Δx = r̂_c J_ori, where J_ori's columns are 0 (root translation), the
// unit vectors (root rotation) and ω_i for a DoF that moves the sensor's bone: row 3c + k of
// column d is (r_c × J_ori[:, d])[k], the rows of imu.orientation_residual_jacobian. Each of the
// 9 rows has the sensor's weight.
//
// Only the 6 root columns and the DoFs that move a row's bone are touched. The sums run over
// fixed blocks of rows (64 points; all sensors in one block), each into its own buffer, added in
// block order: the result does not depend on the number of threads.
//
// Op (namespace posenet_hybrid_normal_equations):
//   twist_rows(p (B, N, 3), n (B, N, 3), e (B, N, 3), w (B, N), joint (B, N) long,
//              R (B, S, 3, 3), es (B, S, 9), ws (S,), sjoint (S,) long,
//              q (B, nd, 3), axes (B, nd, 3), ancestor (J, nd) bool) -> (H (B, D, D), g (B, D))
// with D = 6 + nd, H = Σ w JᵀJ and g = Σ w Jᵀe over all rows (S may be 0).
//   line_residuals(G (B, nb, 4, 4), points (P, 3), bone (P,) long, sample (B, M) long,
//                  n (B, M, 3), m (B, M, 3), valid (B, M) bool) -> [e (B, M, 3), p (B, M, 3)]
// the point-to-line residuals e = (p × n − m)·valid (Eq. 4.3) of the posed surface samples
// p = R_b x + t_b (sample −1: sample 0, weight 0), LocalHybridTracker._video_terms in one pass.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <tuple>
#include <vector>

namespace {

constexpr int64_t kPointBlock = 64;

// H[c_a, c_b] += w Σ_r J[r][a] J[r][b] (upper triangle in column order), g[c_a] += w Σ_r J[r][a] e_r
// for `rows` rows with k active columns `cols` (ascending), J row-major (rows × k).
template <typename T>
inline void accumulate(const T* J, const T* e, int rows, int k, const int* cols, T w, int64_t D,
                       T* H, T* g) {
  for (int a = 0; a < k; ++a) {
    T ga = 0;
    for (int r = 0; r < rows; ++r) ga += J[r * k + a] * e[r];
    g[cols[a]] += w * ga;
    T* Ha = H + cols[a] * D;
    for (int b = a; b < k; ++b) {
      T s = 0;
      for (int r = 0; r < rows; ++r) s += J[r * k + a] * J[r * k + b];
      Ha[cols[b]] += w * s;
    }
  }
}

template <typename T>
void twist_rows_kernel(const at::Tensor& p, const at::Tensor& n, const at::Tensor& e,
                       const at::Tensor& w, const at::Tensor& joint, const at::Tensor& R,
                       const at::Tensor& es, const at::Tensor& ws, const at::Tensor& sjoint,
                       const at::Tensor& q, const at::Tensor& axes, const at::Tensor& ancestor,
                       at::Tensor& H, at::Tensor& g) {
  const int64_t B = p.size(0), N = p.size(1), S = R.size(1), nd = q.size(1), D = 6 + nd;
  const int64_t blocks = (N + kPointBlock - 1) / kPointBlock + (S > 0 ? 1 : 0);
  const T* P = p.data_ptr<T>();
  const T* Nn = n.data_ptr<T>();
  const T* E = e.data_ptr<T>();
  const T* W = w.data_ptr<T>();
  const int64_t* jt = joint.data_ptr<int64_t>();
  const T* Rp = R.data_ptr<T>();
  const T* Es = es.data_ptr<T>();
  const T* Ws = ws.data_ptr<T>();
  const int64_t* sj = sjoint.data_ptr<int64_t>();
  const T* Q = q.data_ptr<T>();
  const T* A = axes.data_ptr<T>();
  const bool* anc = ancestor.data_ptr<bool>();
  std::vector<T> part(static_cast<size_t>(B * blocks * (D * D + D)), T(0));
  at::parallel_for(0, B * blocks, 1, [&](int64_t t0, int64_t t1) {
    std::vector<int> cols(D);
    std::vector<T> J(9 * D);
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t b = t / blocks, blk = t % blocks;
      T* Hb = part.data() + t * (D * D + D);
      T* gb = Hb + D * D;
      const T* qb = Q + b * nd * 3;
      const T* ab = A + b * nd * 3;
      if (blk * kPointBlock < N) {                                       // a block of points
        const int64_t i1 = std::min(N, (blk + 1) * kPointBlock);
        for (int64_t i = blk * kPointBlock; i < i1; ++i) {
          const int64_t r = b * N + i;
          const T wi = W[r];
          if (wi == T(0)) continue;
          const T* pp = P + 3 * r;
          const T* nn = Nn + 3 * r;
          const T nx = nn[0], ny = nn[1], nz = nn[2], px = pp[0], py = pp[1], pz = pp[2];
          const bool* a = anc + jt[r] * nd;
          int k = 6;
          for (int64_t d = 0; d < nd; ++d)
            if (a[d]) cols[k++] = static_cast<int>(6 + d);
          for (int c = 0; c < 6; ++c) cols[c] = c;
          const T mn[9] = {0, nz, -ny, -nz, 0, nx, ny, -nx, 0};             // −n̂
          const T np[9] = {-ny * py - nz * pz, ny * px, nz * px,            // n̂ p̂
                           nx * py, -nx * px - nz * pz, nz * py,
                           nx * pz, ny * pz, -nx * px - ny * py};
          for (int row = 0; row < 3; ++row)
            for (int c = 0; c < 3; ++c) {
              J[row * k + c] = mn[3 * row + c];
              J[row * k + 3 + c] = np[3 * row + c];
            }
          for (int c = 6; c < k; ++c) {
            const int64_t d = cols[c] - 6;
            const T dx = px - qb[3 * d], dy = py - qb[3 * d + 1], dz = pz - qb[3 * d + 2];
            const T wx = ab[3 * d], wy = ab[3 * d + 1], wz = ab[3 * d + 2];
            const T cx = wy * dz - wz * dy, cy = wz * dx - wx * dz, cz = wx * dy - wy * dx;
            J[c] = cy * nz - cz * ny;
            J[k + c] = cz * nx - cx * nz;
            J[2 * k + c] = cx * ny - cy * nx;
          }
          accumulate(J.data(), E + 3 * r, 3, k, cols.data(), wi, D, Hb, gb);
        }
      } else {                                                           // the sensors
        for (int64_t s = 0; s < S; ++s) {
          const T wsv = Ws[s];
          if (wsv == T(0)) continue;
          const T* Rs = Rp + (b * S + s) * 9;
          const bool* a = anc + sj[s] * nd;
          int k = 6;
          for (int64_t d = 0; d < nd; ++d)
            if (a[d]) cols[k++] = static_cast<int>(6 + d);
          for (int c = 0; c < 6; ++c) cols[c] = c;
          for (int c = 0; c < 3; ++c) {                  // column r_c of R
            const T rx = Rs[c], ry = Rs[3 + c], rz = Rs[6 + c];
            T* Jc = J.data() + 3 * c * k;                // rows 3c .. 3c + 2
            for (int row = 0; row < 3; ++row) Jc[row * k] = Jc[row * k + 1] = Jc[row * k + 2] = 0;
            // r × e_x, r × e_y, r × e_z (root rotation columns 3..5)
            const T rc[9] = {0, -rz, ry, rz, 0, -rx, -ry, rx, 0};  // r̂; its column j is r × e_j
            for (int row = 0; row < 3; ++row)
              for (int j = 0; j < 3; ++j) Jc[row * k + 3 + j] = rc[3 * row + j];
            for (int cc = 6; cc < k; ++cc) {
              const int64_t d = cols[cc] - 6;
              const T wx = ab[3 * d], wy = ab[3 * d + 1], wz = ab[3 * d + 2];
              Jc[cc] = ry * wz - rz * wy;
              Jc[k + cc] = rz * wx - rx * wz;
              Jc[2 * k + cc] = rx * wy - ry * wx;
            }
          }
          accumulate(J.data(), Es + (b * S + s) * 9, 9, k, cols.data(), wsv, D, Hb, gb);
        }
      }
    }
  });
  T* Ho = H.data_ptr<T>();
  T* go = g.data_ptr<T>();
  for (int64_t b = 0; b < B; ++b) {
    T* Hb = Ho + b * D * D;
    T* gb = go + b * D;
    for (int64_t blk = 0; blk < blocks; ++blk) {              // block order: thread-independent
      const T* src = part.data() + (b * blocks + blk) * (D * D + D);
      for (int64_t i = 0; i < D; ++i) {
        gb[i] += src[D * D + i];
        for (int64_t j = i; j < D; ++j) Hb[i * D + j] += src[i * D + j];
      }
    }
    for (int64_t i = 0; i < D; ++i)
      for (int64_t j = 0; j < i; ++j) Hb[i * D + j] = Hb[j * D + i];
  }
}

std::tuple<at::Tensor, at::Tensor> twist_rows(
    const at::Tensor& p, const at::Tensor& n, const at::Tensor& e, const at::Tensor& w,
    const at::Tensor& joint, const at::Tensor& R, const at::Tensor& es, const at::Tensor& ws,
    const at::Tensor& sjoint, const at::Tensor& q, const at::Tensor& axes,
    const at::Tensor& ancestor) {
  TORCH_CHECK(p.dim() == 3 && p.size(2) == 3 && n.sizes() == p.sizes() && e.sizes() == p.sizes(),
              "twist_rows: p, n, e (B, N, 3)");
  const int64_t B = p.size(0), N = p.size(1);
  TORCH_CHECK(w.numel() == B * N && joint.numel() == B * N, "twist_rows: w, joint (B, N)");
  TORCH_CHECK(R.dim() == 4 && R.size(0) == B && R.size(2) == 3 && R.size(3) == 3,
              "twist_rows: R (B, S, 3, 3)");
  const int64_t S = R.size(1);
  TORCH_CHECK(es.numel() == B * S * 9 && ws.numel() == S && sjoint.numel() == S,
              "twist_rows: es (B, S, 9), ws (S,), sjoint (S,)");
  TORCH_CHECK(q.dim() == 3 && q.size(0) == B && q.size(2) == 3 && axes.sizes() == q.sizes(),
              "twist_rows: q, axes (B, nd, 3)");
  TORCH_CHECK(ancestor.dim() == 2 && ancestor.size(1) == q.size(1), "twist_rows: ancestor (J, nd)");
  auto st = p.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble, "twist_rows: float32 or float64");
  auto c = [&](const at::Tensor& t) { return t.to(st).contiguous(); };
  at::Tensor pc = c(p), nc = c(n), ec = c(e), wc = c(w), Rc = c(R), esc = c(es), wsc = c(ws);
  at::Tensor qc = c(q), ac = c(axes);
  at::Tensor jc = joint.to(at::kLong).contiguous(), sjc = sjoint.to(at::kLong).contiguous();
  at::Tensor anc = ancestor.to(at::kBool).contiguous();
  const int64_t J = anc.size(0);
  auto in_range = [&](const at::Tensor& t) {
    return t.numel() == 0 || (t.min().item<int64_t>() >= 0 && t.max().item<int64_t>() < J);
  };
  TORCH_CHECK(in_range(jc) && in_range(sjc), "twist_rows: joint index out of range");
  const int64_t D = 6 + q.size(1);
  auto H = at::zeros({B, D, D}, p.options());
  auto g = at::zeros({B, D}, p.options());
  AT_DISPATCH_FLOATING_TYPES(st, "twist_rows", [&] {
    twist_rows_kernel<scalar_t>(pc, nc, ec, wc, jc, Rc, esc, wsc, sjc, qc, ac, anc, H, g);
  });
  return {H, g};
}

template <typename T>
void line_residuals_kernel(const at::Tensor& G, const at::Tensor& pts, const at::Tensor& bone,
                           const at::Tensor& sample, const at::Tensor& n, const at::Tensor& m,
                           const at::Tensor& valid, at::Tensor& E, at::Tensor& P) {
  const int64_t B = sample.size(0), M = sample.size(1), nb = G.size(1);
  const T* g = G.data_ptr<T>();
  const T* x0 = pts.data_ptr<T>();
  const int64_t* bi = bone.data_ptr<int64_t>();
  const int64_t* sm = sample.data_ptr<int64_t>();
  const T* Nn = n.data_ptr<T>();
  const T* Mm = m.data_ptr<T>();
  const bool* V = valid.data_ptr<bool>();
  T* eo = E.data_ptr<T>();
  T* po = P.data_ptr<T>();
  at::parallel_for(0, B * M, 256, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / M, i = std::max<int64_t>(sm[r], 0);
      const T* Gb = g + (b * nb + bi[i]) * 16;
      const T* x = x0 + 3 * i;
      T p[3];
      for (int k = 0; k < 3; ++k)
        p[k] = Gb[4 * k] * x[0] + Gb[4 * k + 1] * x[1] + Gb[4 * k + 2] * x[2] + Gb[4 * k + 3];
      const T* nn = Nn + 3 * r;
      const T* mm = Mm + 3 * r;
      const T v = V[r] ? T(1) : T(0);
      eo[3 * r] = (p[1] * nn[2] - p[2] * nn[1] - mm[0]) * v;
      eo[3 * r + 1] = (p[2] * nn[0] - p[0] * nn[2] - mm[1]) * v;
      eo[3 * r + 2] = (p[0] * nn[1] - p[1] * nn[0] - mm[2]) * v;
      po[3 * r] = p[0], po[3 * r + 1] = p[1], po[3 * r + 2] = p[2];
    }
  });
}

std::vector<at::Tensor> line_residuals(const at::Tensor& G, const at::Tensor& points,
                                       const at::Tensor& bone, const at::Tensor& sample,
                                       const at::Tensor& n, const at::Tensor& m,
                                       const at::Tensor& valid) {
  TORCH_CHECK(G.dim() == 4 && G.size(2) == 4 && G.size(3) == 4, "line_residuals: G (B, nb, 4, 4)");
  TORCH_CHECK(points.dim() == 2 && points.size(1) == 3 && bone.numel() == points.size(0),
              "line_residuals: points (P, 3), bone (P,)");
  TORCH_CHECK(sample.dim() == 2 && sample.size(0) == G.size(0), "line_residuals: sample (B, M)");
  const int64_t B = sample.size(0), M = sample.size(1);
  TORCH_CHECK(n.numel() == B * M * 3 && m.numel() == B * M * 3 && valid.numel() == B * M,
              "line_residuals: n, m (B, M, 3), valid (B, M)");
  auto st = G.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble, "line_residuals: float32 or float64");
  auto c = [&](const at::Tensor& t) { return t.to(st).contiguous(); };
  at::Tensor Gc = c(G), pc = c(points), nc = c(n), mc = c(m);
  at::Tensor bc = bone.to(at::kLong).contiguous(), sc = sample.to(at::kLong).contiguous();
  at::Tensor vc = valid.to(at::kBool).contiguous();
  TORCH_CHECK(bc.numel() == 0 || (bc.min().item<int64_t>() >= 0 && bc.max().item<int64_t>() < G.size(1)),
              "line_residuals: bone index out of range");
  TORCH_CHECK(sc.numel() == 0 || sc.max().item<int64_t>() < points.size(0),
              "line_residuals: sample index out of range");
  auto E = at::empty({B, M, 3}, G.options());
  auto P = at::empty({B, M, 3}, G.options());
  AT_DISPATCH_FLOATING_TYPES(st, "line_residuals", [&] {
    line_residuals_kernel<scalar_t>(Gc, pc, bc, sc, nc, mc, vc, E, P);
  });
  return {E, P};
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_normal_equations, m) {
  m.def("twist_rows(Tensor p, Tensor n, Tensor e, Tensor w, Tensor joint, Tensor R, Tensor es, "
        "Tensor ws, Tensor sjoint, Tensor q, Tensor axes, Tensor ancestor) -> (Tensor, Tensor)");
  m.impl("twist_rows", c10::DispatchKey::CPU, TORCH_FN(twist_rows));
  m.def("line_residuals(Tensor G, Tensor points, Tensor bone, Tensor sample, Tensor n, Tensor m, "
        "Tensor valid) -> Tensor[]");
  m.impl("line_residuals", c10::DispatchKey::CPU, TORCH_FN(line_residuals));
}
