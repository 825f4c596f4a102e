// Forward kinematics of a KinematicChain in one pass per particle (thesis Eq. 2.50).
//
// The same formulas as the eager torch path (posenet_hybrid/body/kinematics.py,
// KinematicChain.state): root motion se3.exp(x[:6]) by Rodrigues with the
// small-angle series of so3.theta_coefficients, DoF rotations I + sin(θ) K + (1 − cos θ) K²,
// per moving joint R_local = Π DoF rotations (slot order), R = R_parent · R_local,
// p = R_parent_global · offset + p_parent; then every output joint from its anchor.
// Only the batching differs: one loop over particles, all joints of a particle in
// registers and a small stack, instead of ~100 batched torch ops.
//
// Op (namespace posenet_hybrid_kinematics):
//   fk(x (B, D), parent (JA,) long, offsets (JA, 3), dof_start (JA + 1,) long,
//      dof_list (m,) long, K (n, 3, 3), K2 (n, 3, 3), axes (n, 3), rest0 (3,),
//      out_anchor (Jo,) long, out_offset (Jo, 3), out_rest (Jo, 3), mode, want_axes)
//   The moving joints are in topological order (parent[k] < k, parent[0] = -1).
//   mode 0: [R (B, Jo, 3, 3), p (B, Jo, 3)] (+ axes (B, n, 3) if want_axes)
//   mode 1: [G (B, Jo, 4, 4)] with t = p − R · out_rest
//   mode 2: [R (Jo, 3, 3, B), p (Jo, 3, B)] (particles last)
//   retract(x (B, D), dx (B, D)) -> (B, D): KinematicChain.retract (see below)
//   line_jacobian(...) -> (B, N, 3, D): KinematicChain.line_jacobian (see below)
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <cmath>
#include <vector>

namespace {

template <typename T>
inline void mm3(const T* A, const T* B, T* C) {  // C = A B (row-major 3x3), C != A, B
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

template <typename T>
inline void mv3(const T* A, const T* v, T* out) {
  for (int i = 0; i < 3; ++i) out[i] = A[3 * i] * v[0] + A[3 * i + 1] * v[1] + A[3 * i + 2] * v[2];
}

template <typename T>
void fk_kernel(const at::Tensor& x, const at::Tensor& parent, const at::Tensor& offsets,
               const at::Tensor& dof_start, const at::Tensor& dof_list, const at::Tensor& K,
               const at::Tensor& K2, const at::Tensor& axes, const at::Tensor& rest0,
               const at::Tensor& out_anchor, const at::Tensor& out_offset,
               const at::Tensor& out_rest, int64_t mode, bool want_axes,
               std::vector<at::Tensor>& outs) {
  const int64_t B = x.size(0), D = x.size(1), JA = parent.size(0), n = K.size(0);
  const int64_t Jo = out_anchor.size(0);
  const T* X = x.data_ptr<T>();
  const int64_t* par = parent.data_ptr<int64_t>();
  const T* off = offsets.data_ptr<T>();
  const int64_t* ds = dof_start.data_ptr<int64_t>();
  const int64_t* dl = dof_list.data_ptr<int64_t>();
  const T* Kp = K.data_ptr<T>();
  const T* K2p = K2.data_ptr<T>();
  const T* ax = axes.data_ptr<T>();
  const T* q0 = rest0.data_ptr<T>();
  const int64_t* oa = out_anchor.data_ptr<int64_t>();
  const T* oo = out_offset.data_ptr<T>();
  const T* orr = out_rest.data_ptr<T>();
  const T small = sizeof(T) == 8 ? T(1e-6) : T(1e-3);  // so3.theta_coefficients' threshold
  T* o0 = outs[0].data_ptr<T>();
  T* o1 = outs.size() > 1 ? outs[1].data_ptr<T>() : nullptr;
  T* oax = want_axes ? outs.back().data_ptr<T>() : nullptr;

  at::parallel_for(0, B, 256, [&](int64_t b0, int64_t b1) {
    std::vector<T> Rg(9 * JA), pg(3 * JA);
    for (int64_t b = b0; b < b1; ++b) {
      const T* xb = X + b * D;
      // root motion se3.exp(v, w): R = I + A W + B W², t = v + B (w × v) + C (w × (w × v))
      const T v0 = xb[0], v1 = xb[1], v2 = xb[2], w0 = xb[3], w1 = xb[4], w2 = xb[5];
      const T th2 = w0 * w0 + w1 * w1 + w2 * w2;
      T A, Bc, Cc;
      if (th2 < small) {
        A = T(1) - th2 / T(6) + th2 * th2 / T(120);
        Bc = T(0.5) - th2 / T(24) + th2 * th2 / T(720);
        Cc = T(1) / T(6) - th2 / T(120) + th2 * th2 / T(5040);
      } else {
        const T t = std::sqrt(th2), s = std::sin(t), c = std::cos(t);
        A = s / t;
        Bc = (T(1) - c) / th2;
        Cc = (t - s) / (th2 * t);
      }
      const T W[9] = {0, -w2, w1, w2, 0, -w0, -w1, w0, 0};
      const T w[3] = {w0, w1, w2};
      T Rr[9];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          const T W2 = w[i] * w[j] - (i == j ? th2 : T(0));
          Rr[3 * i + j] = (i == j ? T(1) : T(0)) + A * W[3 * i + j] + Bc * W2;
        }
      const T wv[3] = {w1 * v2 - w2 * v1, w2 * v0 - w0 * v2, w0 * v1 - w1 * v0};
      const T wwv[3] = {w1 * wv[2] - w2 * wv[1], w2 * wv[0] - w0 * wv[2], w0 * wv[1] - w1 * wv[0]};
      const T tr[3] = {v0 + Bc * wv[0] + Cc * wwv[0], v1 + Bc * wv[1] + Cc * wwv[1],
                       v2 + Bc * wv[2] + Cc * wwv[2]};
      for (int64_t k = 0; k < JA; ++k) {
        const T* Rp;
        T pp[3];
        if (par[k] < 0) {
          Rp = Rr;
          mv3(Rr, q0, pp);
          for (int i = 0; i < 3; ++i) pp[i] += tr[i];
        } else {
          Rp = &Rg[9 * par[k]];
          mv3(Rp, off + 3 * k, pp);
          for (int i = 0; i < 3; ++i) pp[i] += pg[3 * par[k] + i];
        }
        // R_local = Π_slots exp(θ K); axes ω' = (R_parent · earlier slots) ω
        T L[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, tmp[9], Rd[9];
        bool first = true;
        for (int64_t s = ds[k]; s < ds[k + 1]; ++s) {
          const int64_t i = dl[s];
          if (oax) {
            T M[9], a[3];
            if (first) {
              for (int e = 0; e < 9; ++e) M[e] = Rp[e];
            } else {
              mm3(Rp, L, M);
            }
            mv3(M, ax + 3 * i, a);
            T* dst = oax + (b * n + i) * 3;
            dst[0] = a[0], dst[1] = a[1], dst[2] = a[2];
          }
          const T th = xb[6 + i], sn = std::sin(th), cm = T(1) - std::cos(th);
          const T* Ki = Kp + 9 * i;
          const T* K2i = K2p + 9 * i;
          for (int e = 0; e < 9; ++e) Rd[e] = ((e % 4 == 0) ? T(1) : T(0)) + sn * Ki[e] + cm * K2i[e];
          if (first) {
            for (int e = 0; e < 9; ++e) L[e] = Rd[e];
            first = false;
          } else {
            mm3(L, Rd, tmp);
            for (int e = 0; e < 9; ++e) L[e] = tmp[e];
          }
        }
        if (first) {
          for (int e = 0; e < 9; ++e) Rg[9 * k + e] = Rp[e];
        } else {
          mm3(Rp, L, &Rg[9 * k]);
        }
        for (int i = 0; i < 3; ++i) pg[3 * k + i] = pp[i];
      }
      // output joints from their anchors: R = R_a, p = R_a · offset + p_a
      for (int64_t j = 0; j < Jo; ++j) {
        const T* Ra = &Rg[9 * oa[j]];
        T p[3];
        mv3(Ra, oo + 3 * j, p);
        for (int i = 0; i < 3; ++i) p[i] += pg[3 * oa[j] + i];
        if (mode == 0) {
          T* R = o0 + (b * Jo + j) * 9;
          for (int e = 0; e < 9; ++e) R[e] = Ra[e];
          T* P = o1 + (b * Jo + j) * 3;
          P[0] = p[0], P[1] = p[1], P[2] = p[2];
        } else if (mode == 1) {
          T* G = o0 + (b * Jo + j) * 16;
          T Rq[3];
          mv3(Ra, orr + 3 * j, Rq);
          for (int i = 0; i < 3; ++i) {
            for (int c = 0; c < 3; ++c) G[4 * i + c] = Ra[3 * i + c];
            G[4 * i + 3] = p[i] - Rq[i];
          }
          G[12] = 0, G[13] = 0, G[14] = 0, G[15] = 1;
        } else {
          for (int e = 0; e < 9; ++e) o0[(j * 9 + e) * B + b] = Ra[e];
          for (int i = 0; i < 3; ++i) o1[(j * 3 + i) * B + b] = p[i];
        }
      }
    }
  });
}

std::vector<at::Tensor> fk(const at::Tensor& x, const at::Tensor& parent, const at::Tensor& offsets,
                           const at::Tensor& dof_start, const at::Tensor& dof_list,
                           const at::Tensor& K, const at::Tensor& K2, const at::Tensor& axes,
                           const at::Tensor& rest0, const at::Tensor& out_anchor,
                           const at::Tensor& out_offset, const at::Tensor& out_rest, int64_t mode,
                           bool want_axes) {
  TORCH_CHECK(x.dim() == 2 && x.device().is_cpu(), "fk: x must be a (B, D) CPU tensor");
  TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble,
              "fk: x must be float32 or float64");
  TORCH_CHECK(mode >= 0 && mode <= 2, "fk: mode must be 0, 1 or 2");
  TORCH_CHECK(x.size(1) == 6 + K.size(0), "fk: x must have 6 + n columns");
  auto xc = x.contiguous();
  const int64_t B = x.size(0), Jo = out_anchor.size(0), n = K.size(0);
  auto opt = x.options();
  std::vector<at::Tensor> outs;
  if (mode == 0) {
    outs.push_back(at::empty({B, Jo, 3, 3}, opt));
    outs.push_back(at::empty({B, Jo, 3}, opt));
  } else if (mode == 1) {
    outs.push_back(at::empty({B, Jo, 4, 4}, opt));
  } else {
    outs.push_back(at::empty({Jo, 3, 3, B}, opt));
    outs.push_back(at::empty({Jo, 3, B}, opt));
  }
  if (want_axes) outs.push_back(at::empty({B, n, 3}, opt));
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "fk", [&] {
    auto c = [&](const at::Tensor& t) { return t.to(x.scalar_type()).contiguous(); };
    auto l = [](const at::Tensor& t) { return t.to(at::kLong).contiguous(); };
    fk_kernel<scalar_t>(xc, l(parent), c(offsets), l(dof_start), l(dof_list), c(K), c(K2), c(axes),
                        c(rest0), l(out_anchor), c(out_offset), c(out_rest), mode, want_axes, outs);
  });
  return outs;
}

// ---------------------------------------------------------------------------------------------
// retract(x, dx): the pose step of KinematicChain.retract, root G ← se3.exp(dx[:6]) · se3.exp(x[:6])
// re-expressed by se3.log, angles x[6:] + dx[6:]. The formulas of geometry/se3.py and so3.py:
// Rodrigues R = I + A ŵ + B ŵ², t = (I + B ŵ + C ŵ²) v, the series of so3.theta_coefficients
// below θ² < 1e-6 (float64) / 1e-3 (float32); the log through the largest-pivot quaternion
// (quaternion.from_matrix) and 2·atan2(|q_xyz|, q_w) (quaternion.to_axis_angle), v = V⁻¹ t with
// V⁻¹ = I − ŵ/2 + D ŵ² (so3.left_jacobian_inverse). One pass per pose instead of ~150 torch ops.
template <typename T>
inline T small_theta2() { return sizeof(T) == 8 ? T(1e-6) : T(1e-3); }

template <typename T>
inline void hat3(const T* w, T* W) {
  W[0] = 0, W[1] = -w[2], W[2] = w[1];
  W[3] = w[2], W[4] = 0, W[5] = -w[0];
  W[6] = -w[1], W[7] = w[0], W[8] = 0;
}

template <typename T>
void se3_exp(const T* xi, T* R, T* t) {  // xi = (v, w)
  const T* v = xi;
  const T* w = xi + 3;
  const T th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  T A, Bc, C;
  if (th2 < small_theta2<T>()) {
    A = T(1) - th2 / T(6) + th2 * th2 / T(120);
    Bc = T(0.5) - th2 / T(24) + th2 * th2 / T(720);
    C = T(1.0 / 6.0) - th2 / T(120) + th2 * th2 / T(5040);
  } else {
    const T th = std::sqrt(th2), s = std::sin(th), c = std::cos(th);
    A = s / th, Bc = (T(1) - c) / th2, C = (th - s) / (th2 * th);
  }
  T W[9], W2[9], V[9];
  hat3(w, W);
  mm3(W, W, W2);
  for (int e = 0; e < 9; ++e) {
    const T I = (e % 4 == 0) ? T(1) : T(0);
    R[e] = I + A * W[e] + Bc * W2[e];
    V[e] = I + Bc * W[e] + C * W2[e];
  }
  mv3(V, v, t);
}

template <typename T>
void se3_log(const T* R, const T* t, T* xi) {
  const T r00 = R[0], r01 = R[1], r02 = R[2], r10 = R[3], r11 = R[4], r12 = R[5], r20 = R[6],
          r21 = R[7], r22 = R[8];
  const T piv[4] = {1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                    1 - r00 - r11 + r22};
  int k = 0;
  for (int i = 1; i < 4; ++i)
    if (piv[i] > piv[k]) k = i;
  T q[4];
  switch (k) {
    case 0: q[0] = piv[0], q[1] = r21 - r12, q[2] = r02 - r20, q[3] = r10 - r01; break;
    case 1: q[0] = r21 - r12, q[1] = piv[1], q[2] = r01 + r10, q[3] = r02 + r20; break;
    case 2: q[0] = r02 - r20, q[1] = r01 + r10, q[2] = piv[2], q[3] = r12 + r21; break;
    default: q[0] = r10 - r01, q[1] = r02 + r20, q[2] = r12 + r21, q[3] = piv[3];
  }
  const T den = T(2) * std::sqrt(std::max(piv[k], T(0.1)));
  T n = 0;
  for (int i = 0; i < 4; ++i) q[i] /= den, n += q[i] * q[i];
  n = std::sqrt(n);  // ≈ 1: a rotation's quaternion is never near zero
  const T sg = q[0] < 0 ? T(-1) : T(1);
  for (int i = 0; i < 4; ++i) q[i] = sg * q[i] / n;
  const T n2 = q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
  T factor;
  if (n2 < (sizeof(T) == 8 ? T(1e-8) : T(1e-4))) {
    factor = T(2) / q[0] - T(2.0 / 3.0) * n2 / (q[0] * q[0] * q[0]);
  } else {
    const T nv = std::sqrt(n2);
    factor = T(2) * std::atan2(nv, q[0]) / nv;
  }
  T w[3] = {factor * q[1], factor * q[2], factor * q[3]};
  const T th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  T D;
  if (th2 < small_theta2<T>()) {
    D = T(1.0 / 12.0) + th2 / T(720) + th2 * th2 / T(30240);
  } else {
    const T half = T(0.5) * std::sqrt(th2);
    D = (T(1) - half * std::cos(half) / std::sin(half)) / th2;
  }
  T W[9], W2[9], Vi[9];
  hat3(w, W);
  mm3(W, W, W2);
  for (int e = 0; e < 9; ++e) Vi[e] = ((e % 4 == 0) ? T(1) : T(0)) - T(0.5) * W[e] + D * W2[e];
  mv3(Vi, t, xi);
  xi[3] = w[0], xi[4] = w[1], xi[5] = w[2];
}

template <typename T>
void retract_kernel(const at::Tensor& x, const at::Tensor& dx, at::Tensor& out) {
  const int64_t B = x.size(0), D = x.size(1);
  const T* X = x.data_ptr<T>();
  const T* DX = dx.data_ptr<T>();
  T* O = out.data_ptr<T>();
  at::parallel_for(0, B, 256, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) {
      const T* xb = X + b * D;
      const T* db = DX + b * D;
      T* ob = O + b * D;
      T R1[9], t1[3], R2[9], t2[3], R[9], t[3];
      se3_exp(db, R1, t1);
      se3_exp(xb, R2, t2);
      mm3(R1, R2, R);
      mv3(R1, t2, t);
      for (int i = 0; i < 3; ++i) t[i] += t1[i];
      se3_log(R, t, ob);
      for (int64_t d = 6; d < D; ++d) ob[d] = xb[d] + db[d];
    }
  });
}

at::Tensor retract(const at::Tensor& x, const at::Tensor& dx) {
  TORCH_CHECK(x.dim() == 2 && x.size(1) >= 6 && x.device().is_cpu(), "retract: x must be (B, D ≥ 6) on the CPU");
  TORCH_CHECK(dx.sizes() == x.sizes() && dx.scalar_type() == x.scalar_type(),
              "retract: dx must have x's shape and dtype");
  TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble,
              "retract: float32 or float64");
  auto xc = x.contiguous(), dc = dx.contiguous();
  auto out = at::empty_like(xc);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "retract", [&] { retract_kernel<scalar_t>(xc, dc, out); });
  return out;
}

// ---------------------------------------------------------------------------------------------
// line_jacobian: the point-to-line Jacobian −n̂ J_p (Eq. 4.4 with the pose Jacobian of Eq. 2.58)
// of posed points p with line directions n, rows scaled by valid. J_p's columns: [I | −p̂] for the
// root twist, ω_i × (p − q_i) for a DoF i that moves the point's bone (ancestor[j][i]), else 0;
// so the columns of −n̂ J_p are −n̂, n̂ p̂ and (ω_i × (p − q_i)) × n. The same numbers as the eager
// −(so3.hat(n) @ KinematicChain.pose_jacobian(...)) up to rounding, without the (B, N, n, 3)
// cross products of the DoFs that do not move the point.
//   line_jacobian(p (B, N, 3), n (B, N, 3), valid (B, N), q (B, nd, 3), w (B, nd, 3),
//                 joint (B, N) long, ancestor (J, nd) bool) -> (B, N, 3, 6 + nd)
template <typename T>
void line_jacobian_kernel(const at::Tensor& p, const at::Tensor& n, const at::Tensor& valid,
                          const at::Tensor& q, const at::Tensor& w, const at::Tensor& joint,
                          const at::Tensor& ancestor, at::Tensor& out) {
  const int64_t B = p.size(0), N = p.size(1), nd = q.size(1), D = 6 + nd;
  const T* P = p.data_ptr<T>();
  const T* Nn = n.data_ptr<T>();
  const T* V = valid.data_ptr<T>();
  const T* Q = q.data_ptr<T>();
  const T* W = w.data_ptr<T>();
  const int64_t* jt = joint.data_ptr<int64_t>();
  const bool* anc = ancestor.data_ptr<bool>();
  T* O = out.data_ptr<T>();
  at::parallel_for(0, B * N, 64, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / N;
      const T* pp = P + 3 * r;
      const T* nn = Nn + 3 * r;
      const T v = V[r];
      T* o = O + r * 3 * D;  // rows 0..2, D columns each
      const int64_t j = jt[r];
      const T nx = nn[0], ny = nn[1], nz = nn[2], px = pp[0], py = pp[1], pz = pp[2];
      // −n̂
      const T mn[9] = {0, nz, -ny, -nz, 0, nx, ny, -nx, 0};
      // n̂ p̂
      const T np[9] = {-ny * py - nz * pz, ny * px, nz * px,
                       nx * py, -nx * px - nz * pz, nz * py,
                       nx * pz, ny * pz, -nx * px - ny * py};
      for (int i = 0; i < 3; ++i) {
        for (int c = 0; c < 3; ++c) {
          o[i * D + c] = v * mn[3 * i + c];
          o[i * D + 3 + c] = v * np[3 * i + c];
        }
      }
      const bool* a = anc + j * nd;
      const T* qb = Q + b * nd * 3;
      const T* wb = W + b * nd * 3;
      for (int64_t d = 0; d < nd; ++d) {
        if (!a[d]) {
          o[6 + d] = 0, o[D + 6 + d] = 0, o[2 * D + 6 + d] = 0;
          continue;
        }
        const T dx = px - qb[3 * d], dy = py - qb[3 * d + 1], dz = pz - qb[3 * d + 2];
        const T wx = wb[3 * d], wy = wb[3 * d + 1], wz = wb[3 * d + 2];
        const T cx = wy * dz - wz * dy, cy = wz * dx - wx * dz, cz = wx * dy - wy * dx;
        o[6 + d] = v * (cy * nz - cz * ny);
        o[D + 6 + d] = v * (cz * nx - cx * nz);
        o[2 * D + 6 + d] = v * (cx * ny - cy * nx);
      }
    }
  });
}

at::Tensor line_jacobian(const at::Tensor& p, const at::Tensor& n, const at::Tensor& valid,
                         const at::Tensor& q, const at::Tensor& w, const at::Tensor& joint,
                         const at::Tensor& ancestor) {
  TORCH_CHECK(p.dim() == 3 && p.size(2) == 3 && n.sizes() == p.sizes(), "line_jacobian: p, n (B, N, 3)");
  const int64_t B = p.size(0), N = p.size(1);
  TORCH_CHECK(valid.numel() == B * N && joint.numel() == B * N, "line_jacobian: valid, joint (B, N)");
  TORCH_CHECK(q.dim() == 3 && q.size(0) == B && q.size(2) == 3 && w.sizes() == q.sizes(),
              "line_jacobian: q, w (B, nd, 3)");
  TORCH_CHECK(ancestor.dim() == 2 && ancestor.size(1) == q.size(1), "line_jacobian: ancestor (J, nd)");
  auto st = p.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble, "line_jacobian: float32 or float64");
  auto c = [&](const at::Tensor& t) { return t.to(st).contiguous(); };
  at::Tensor pc = c(p), nc = c(n), vc = c(valid), qc = c(q), wc = c(w);
  at::Tensor jc = joint.to(at::kLong).contiguous(), ac = ancestor.to(at::kBool).contiguous();
  TORCH_CHECK(jc.numel() == 0 || (jc.min().item<int64_t>() >= 0 && jc.max().item<int64_t>() < ac.size(0)),
              "line_jacobian: joint index out of range");
  auto out = at::empty({B, N, 3, 6 + q.size(1)}, p.options());
  AT_DISPATCH_FLOATING_TYPES(st, "line_jacobian", [&] {
    line_jacobian_kernel<scalar_t>(pc, nc, vc, qc, wc, jc, ac, out);
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_kinematics, m) {
  m.def("fk(Tensor x, Tensor parent, Tensor offsets, Tensor dof_start, Tensor dof_list, "
        "Tensor K, Tensor K2, Tensor axes, Tensor rest0, Tensor out_anchor, Tensor out_offset, "
        "Tensor out_rest, int mode, bool want_axes) -> Tensor[]");
  m.def("retract(Tensor x, Tensor dx) -> Tensor");
  m.impl("fk", c10::DispatchKey::CPU, TORCH_FN(fk));
  m.def("line_jacobian(Tensor p, Tensor n, Tensor valid, Tensor q, Tensor w, Tensor joint, "
        "Tensor ancestor) -> Tensor");
  m.impl("retract", c10::DispatchKey::CPU, TORCH_FN(retract));
  m.impl("line_jacobian", c10::DispatchKey::CPU, TORCH_FN(line_jacobian));
}
