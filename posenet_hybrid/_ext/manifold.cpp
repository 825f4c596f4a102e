// g⁻¹ of the IMU sensor manifold (thesis Eq. 5.8–5.32) in one pass per particle.
//
// The same formulas, in the same order, as the eager torch path
// (posenet_hybrid/tracking/manifold.py ManifoldMap.g_inv and tracking/ik.py _sp2, _ball,
// _select, _atan2, _safe_sqrt; geometry quaternion/so3 component kernels): the root
// rotation from the root sensor (or the active root rotation), then level by level each
// sensor's ball joint R_j = (R_root Π above)ᵀ R_TS R_BSᵀ (Π below)ᵀ as quaternion
// products, both Paden-Kahan branches, and the branch inside the joint limits closest to
// the reference. Only the batching differs: all sensors of one particle in a loop, no
// padded chains (a padded DoF is the identity quaternion, whose product is exact).
// No -ffast-math: the limits may be ±inf and the comparisons follow the eager ones.
//
// Op (namespace posenet_hybrid_manifold):
//   g_inv(xa (B, d), q (B, S, 4), ref (B, D) or (0,), limits, tol, plan (long), chain_axes
//         (n, 3), ent_f (E, 21): axes3 (9), p3 (3), lo (3), hi (3), ctr (3); qBS (S, 4),
//         rest_root (3)) -> [x (B, D), valid (B, S) bool]
//   plan = [n, S, E, n_levels, root_sensor (-1: active root), root_offset,
//           identity_offsets, n_active, active_dofs (n_active),
//           level_start (n_levels + 1), root_below_len, root_below (…),
//           per entry: sensor, dof0, dof1, dof2, n_above, above (…), n_below, below (…)]
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <cmath>
#include <limits>
#include <vector>

namespace {

template <typename T>
struct Q {
  T w, x, y, z;
};
template <typename T>
struct V {
  T x, y, z;
};

template <typename T>
inline Q<T> qmul(const Q<T>& a, const Q<T>& b) {
  return {a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z, a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
          a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x, a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w};
}
template <typename T>
inline Q<T> qconj(const Q<T>& a) {
  return {a.w, -a.x, -a.y, -a.z};
}
template <typename T>
inline T dot(const V<T>& a, const V<T>& b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}
template <typename T>
inline V<T> cross(const V<T>& a, const V<T>& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
template <typename T>
inline V<T> qrotate(const Q<T>& q, const V<T>& v) {  // v + w t + u × t, t = 2 u × v
  const V<T> u{q.x, q.y, q.z};
  const V<T> c = cross(u, v);
  const V<T> t{2 * c.x, 2 * c.y, 2 * c.z};
  const V<T> ut = cross(u, t);
  return {v.x + q.w * t.x + ut.x, v.y + q.w * t.y + ut.y, v.z + q.w * t.z + ut.z};
}
template <typename T>
inline Q<T> qaxis(T theta, const V<T>& a) {  // (cos θ/2, sin θ/2 · ω)
  const T s = std::sin(T(0.5) * theta), c = std::cos(T(0.5) * theta);
  return {c, s * a.x, s * a.y, s * a.z};
}
template <typename T>
inline Q<T> qnormalize(const Q<T>& a) {
  const T n2 = a.w * a.w + a.x * a.x + a.y * a.y + a.z * a.z;
  const T n = std::sqrt(n2 > std::numeric_limits<T>::min() ? n2 : T(1));
  return {a.w / n, a.x / n, a.y / n, a.z / n};
}
template <typename T>
inline V<T> qlog(const Q<T>& q) {  // quaternion.to_axis_angle_components
  const T sign = q.w < 0 ? T(-1) : T(1);
  const T w = q.w * sign;
  const V<T> v{q.x * sign, q.y * sign, q.z * sign};
  const T n2 = dot(v, v);
  const bool small = n2 < (sizeof(T) == 8 ? T(1e-8) : T(1e-4));
  T factor;
  if (small) {
    factor = T(2) / w - T(2.0 / 3.0) * n2 / (w * w * w);
  } else {
    const T n = std::sqrt(n2);
    factor = T(2) * std::atan2(n, w) / n;
  }
  return {factor * v.x, factor * v.y, factor * v.z};
}
template <typename T>
inline Q<T> from_axis_angle(const V<T>& w) {
  const T th2 = dot(w, w);
  const bool small = th2 < (sizeof(T) == 8 ? T(1e-6) : T(1e-3));
  T hs, ch;
  if (small) {
    hs = T(0.5) - th2 / T(48) + th2 * th2 / T(3840);
    ch = T(1) - th2 / T(8) + th2 * th2 / T(384);
  } else {
    const T t = std::sqrt(th2);
    hs = std::sin(T(0.5) * t) / t;
    ch = std::cos(T(0.5) * t);
  }
  return {ch, hs * w.x, hs * w.y, hs * w.z};
}
template <typename T>
inline V<T> left_jacobian_inverse(const V<T>& w, const V<T>& t) {
  const T th2 = dot(w, w);
  T D;
  if (th2 < (sizeof(T) == 8 ? T(1e-6) : T(1e-3))) {
    D = T(1.0 / 12) + th2 / T(720) + th2 * th2 / T(30240);
  } else {
    const T half = T(0.5) * std::sqrt(th2);
    D = (T(1) - half * std::cos(half) / std::sin(half)) / th2;
  }
  const V<T> wt = cross(w, t), wwt = cross(w, wt);
  return {t.x - T(0.5) * wt.x + D * wwt.x, t.y - T(0.5) * wt.y + D * wwt.y,
          t.z - T(0.5) * wt.z + D * wwt.z};
}
// ik._atan2: 0 where (x, y) is (numerically) 0; thr = (eps·scale2)² or eps²
template <typename T>
inline T atan2s(T y, T x, T thr) {
  const bool zero = (x * x + y * y) <= thr + std::numeric_limits<T>::min();
  return std::atan2(zero ? T(0) : y, zero ? T(1) : x);
}
template <typename T>
inline V<T> rotate_about(T s, T c, const V<T>& w, const V<T>& v) {  // so3.rotate_about_axis
  const V<T> k = cross(w, v);
  const T d = dot(w, v) * (T(1) - c);
  return {v.x * c + k.x * s + w.x * d, v.y * c + k.y * s + w.y * d, v.z * c + k.z * s + w.z * d};
}
template <typename T>
inline T wrap_to(T theta, T center) {
  const T two_pi = T(6.283185307179586476925286766559);
  return theta + two_pi * std::nearbyint((center - theta) / two_pi);
}

template <typename T>
void g_inv_kernel(const at::Tensor& xa_t, const at::Tensor& q_t, const at::Tensor& ref_t,
                  bool limits, double tol_d, const std::vector<int64_t>& plan,
                  const at::Tensor& chain_axes_t, const at::Tensor& ent_t, const at::Tensor& qbs_t,
                  const at::Tensor& rest_t, at::Tensor& x_t, at::Tensor& valid_t) {
  const int64_t n = plan[0], S = plan[1], E = plan[2], L = plan[3], root_sensor = plan[4],
                root_offset = plan[5], na = plan[7];
  const bool identity_offsets = plan[6] != 0;
  const int64_t* active = plan.data() + 8;
  const int64_t* level_start = active + na;
  const int64_t n_root_below = level_start[L + 1];
  const int64_t* root_below = level_start + L + 2;
  // entry offsets into plan
  std::vector<int64_t> ent(E);
  {
    int64_t pos = (root_below - plan.data()) + n_root_below;
    for (int64_t e = 0; e < E; ++e) {
      ent[e] = pos;
      pos += 4;
      pos += 1 + plan[pos];
      pos += 1 + plan[pos];
    }
  }
  const int64_t B = xa_t.size(0), d = xa_t.size(1), D = 6 + n;
  const bool use_ref = ref_t.numel() > 0;
  const T* XA = xa_t.data_ptr<T>();
  const T* QS = q_t.data_ptr<T>();
  const T* REF = use_ref ? ref_t.data_ptr<T>() : nullptr;
  const T* CAX = chain_axes_t.data_ptr<T>();
  const T* EF = ent_t.data_ptr<T>();
  const T* QBS = qbs_t.data_ptr<T>();
  const T* Q0 = rest_t.data_ptr<T>();
  T* X = x_t.data_ptr<T>();
  bool* VALID = valid_t.data_ptr<bool>();
  const T tol = T(tol_d);
  const T eps = std::numeric_limits<T>::epsilon();

  auto chain_axis = [&](int64_t i) { return V<T>{CAX[3 * i], CAX[3 * i + 1], CAX[3 * i + 2]}; };

  at::parallel_for(0, B, 64, [&](int64_t b0, int64_t b1) {
    std::vector<T> table(n + 1), fresh(3 * E);
    std::vector<Q<T>> qcache(n + 1);      // exp(θ_i ω̂_i) of each DoF, formed once per particle
    std::vector<char> cached(n + 1);
    for (int64_t b = b0; b < b1; ++b) {
      const T* xa = XA + b * d;
      const T* qb = QS + b * S * 4;
      bool* valid = VALID + b * S;
      for (int64_t s = 0; s < S; ++s) valid[s] = true;
      for (int64_t i = 0; i <= n; ++i) table[i] = T(0), cached[i] = 0;
      for (int64_t k = 0; k < na; ++k) table[active[k]] = xa[root_offset + k];
      auto target = [&](int64_t s) {  // q_TS ∘ q_BSᶜ (Eq. 5.11)
        const Q<T> qs = qnormalize(Q<T>{qb[4 * s], qb[4 * s + 1], qb[4 * s + 2], qb[4 * s + 3]});
        if (identity_offsets) return qs;
        const T* o = QBS + 4 * s;
        return qmul(qs, qconj(Q<T>{o[0], o[1], o[2], o[3]}));
      };
      auto chain = [&](const int64_t* list, int64_t len, Q<T> start, bool has_start, bool& any) {
        Q<T> out = start;
        any = has_start;
        for (int64_t k = 0; k < len; ++k) {
          const int64_t i = list[k];
          if (!cached[i]) qcache[i] = qaxis(table[i], chain_axis(i)), cached[i] = 1;
          const Q<T>& f = qcache[i];
          out = any ? qmul(out, f) : f;
          any = true;
        }
        return out;
      };
      Q<T> q_root;
      V<T> w_root;
      if (root_sensor >= 0) {  // R_root = R_TB,s (Π below)ᵀ
        q_root = target(root_sensor);
        bool any;
        const Q<T> below = chain(root_below, n_root_below, Q<T>{1, 0, 0, 0}, false, any);
        if (any) q_root = qmul(q_root, qconj(below));
        w_root = qlog(q_root);
      } else {
        w_root = V<T>{xa[3], xa[4], xa[5]};
        q_root = from_axis_angle(w_root);
      }
      for (int64_t lv = 0; lv < L; ++lv) {
        for (int64_t e = level_start[lv]; e < level_start[lv + 1]; ++e) {
          const int64_t* pe = plan.data() + ent[e];
          const int64_t s = pe[0];
          const int64_t* dofs = pe + 1;
          const int64_t n_above = pe[4];
          const int64_t* above = pe + 5;
          const int64_t n_below = above[n_above];
          const int64_t* below = above + n_above + 1;
          bool any;
          const Q<T> A = chain(above, n_above, q_root, true, any);
          Q<T> qj = qmul(qconj(A), target(s));
          const Q<T> Bq = chain(below, n_below, Q<T>{1, 0, 0, 0}, false, any);
          if (any) qj = qmul(qj, qconj(Bq));  // Eq. (5.13)
          const T* f = EF + 21 * e;
          const V<T> a1{f[0], f[1], f[2]}, a2{f[3], f[4], f[5]}, a3{f[6], f[7], f[8]};
          const V<T> p3{f[9], f[10], f[11]};
          const V<T> q3 = qrotate(qj, a3), u = qrotate(qj, p3);
          // _sp2(p = a3, q = q3, w1 = a1, w2 = a2), Eq. (5.16)–(5.29)
          const V<T>&p = a3, &qv = q3, &w1 = a1, &w2 = a2;
          const T w12 = dot(w1, w2);
          const V<T> xx = cross(w1, w2);
          const T n2 = dot(xx, xx);
          const bool parallel = n2 <= tol;
          const T den = parallel ? T(1) : n2;
          const T w1q = dot(w1, qv), w2p = dot(w2, p);
          const T alpha = (w1q - w12 * w2p) / den;
          const T beta = (w2p - w12 * w1q) / den;
          const T pp = dot(p, p), qq = dot(qv, qv);
          const T g2n = pp - alpha * alpha - beta * beta - T(2) * alpha * beta * w12;
          const T gr = g2n / den;
          const T gamma = gr > eps * eps ? std::sqrt(gr) : T(0);
          const V<T> bb{alpha * w1.x + beta * w2.x, alpha * w1.y + beta * w2.y,
                        alpha * w1.z + beta * w2.z};
          const T s2b = dot(w2, cross(p, bb)), s2x = dot(w2, cross(p, xx));
          const T c2b = dot(p, bb) - w2p * w2p, c2x = dot(p, xx);
          const T s1b = dot(w1, cross(bb, qv)), s1x = dot(w1, cross(xx, qv));
          const T c1b = dot(bb, qv) - w1q * w1q, c1x = dot(xx, qv);
          const T scale2 = std::max(pp, qq);
          const T es = eps * scale2, thr = es * es;
          valid[s] = !parallel && scale2 > 0 && g2n >= -tol * scale2 &&
                     std::abs(pp - qq) <= tol * scale2;
          // _ball: θ3 by subproblem 1 for each (θ1, θ2)
          const V<T> n3 = cross(a3, p3);
          T sols[2][3];
          for (int k = 0; k < 2; ++k) {
            const T g = k == 0 ? gamma : -gamma;
            const T t2 = atan2s(s2b + g * s2x, c2b + g * c2x, thr);
            const T t1 = atan2s(s1b + g * s1x, c1b + g * c1x, thr);
            V<T> v = rotate_about(-std::sin(t1), std::cos(t1), a1, u);
            v = rotate_about(-std::sin(t2), std::cos(t2), a2, v);
            sols[k][0] = t1;
            sols[k][1] = t2;
            sols[k][2] = atan2s(dot(n3, v), dot(p3, v), eps * eps);
          }
          // _select: wrap to the reference (or the limits' centre), score, limit penalty
          T best[3], best_score = 0;
          for (int k = 0; k < 2; ++k) {
            T sol[3], score = 0, viol = 0;
            for (int m = 0; m < 3; ++m) {
              const T r = use_ref ? REF[b * D + 6 + dofs[m]] : T(0);
              T t = sols[k][m];
              if (use_ref) {
                t = wrap_to(t, r);
              } else if (limits) {
                t = wrap_to(t, f[18 + m]);
              }
              sol[m] = t;
              score += (t - r) * (t - r);
              if (limits) {
                viol += std::max(f[12 + m] - t, T(0)) + std::max(t - f[15 + m], T(0));
              }
            }
            if (limits) score = score + T(1e4) * (viol > T(1e-9) ? T(1) : T(0));
            if (k == 0 || score < best_score) {
              best_score = score;
              for (int m = 0; m < 3; ++m) best[m] = sol[m];
            }
          }
          for (int m = 0; m < 3; ++m) fresh[3 * e + m] = best[m];
        }
        for (int64_t e = level_start[lv]; e < level_start[lv + 1]; ++e) {
          const int64_t* dofs = plan.data() + ent[e] + 1;
          for (int m = 0; m < 3; ++m) table[dofs[m]] = fresh[3 * e + m], cached[dofs[m]] = 0;
        }
      }
      // root twist (v, ω) with the root joint at the active position p: t = p − R q0, v = V⁻¹ t
      const V<T> Rq0 = qrotate(q_root, V<T>{Q0[0], Q0[1], Q0[2]});
      const V<T> t{xa[0] - Rq0.x, xa[1] - Rq0.y, xa[2] - Rq0.z};
      const V<T> v = left_jacobian_inverse(w_root, t);
      T* xb = X + b * D;
      xb[0] = v.x, xb[1] = v.y, xb[2] = v.z, xb[3] = w_root.x, xb[4] = w_root.y, xb[5] = w_root.z;
      for (int64_t i = 0; i < n; ++i) xb[6 + i] = table[i];
    }
  });
}

std::vector<at::Tensor> g_inv(const at::Tensor& xa, const at::Tensor& q, const at::Tensor& ref,
                              bool limits, double tol, const at::Tensor& plan,
                              const at::Tensor& chain_axes, const at::Tensor& ent_f,
                              const at::Tensor& qbs, const at::Tensor& rest_root) {
  TORCH_CHECK(xa.dim() == 2 && xa.device().is_cpu(), "g_inv: xa must be a (B, d) CPU tensor");
  TORCH_CHECK(xa.scalar_type() == at::kFloat || xa.scalar_type() == at::kDouble,
              "g_inv: xa must be float32 or float64");
  const auto pl = plan.to(at::kLong).contiguous();
  std::vector<int64_t> p(pl.data_ptr<int64_t>(), pl.data_ptr<int64_t>() + pl.numel());
  TORCH_CHECK(p.size() >= 8, "g_inv: bad plan");
  const int64_t n = p[0], S = p[1], B = xa.size(0);
  TORCH_CHECK(q.dim() == 3 && q.size(0) == B && q.size(1) == S && q.size(2) == 4,
              "g_inv: q must be (B, S, 4)");
  TORCH_CHECK(ref.numel() == 0 || (ref.dim() == 2 && ref.size(0) == B && ref.size(1) == 6 + n),
              "g_inv: ref must be (B, D) or empty");
  auto x = at::empty({B, 6 + n}, xa.options());
  auto valid = at::empty({B, S}, xa.options().dtype(at::kBool));
  AT_DISPATCH_FLOATING_TYPES(xa.scalar_type(), "g_inv", [&] {
    auto c = [&](const at::Tensor& t) { return t.to(xa.scalar_type()).contiguous(); };
    g_inv_kernel<scalar_t>(c(xa), c(q), ref.numel() ? c(ref) : ref, limits, tol, p, c(chain_axes),
                           c(ent_f), c(qbs), c(rest_root), x, valid);
  });
  return {x, valid};
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_manifold, m) {
  m.def("g_inv(Tensor xa, Tensor q, Tensor ref, bool limits, float tol, Tensor plan, "
        "Tensor chain_axes, Tensor ent_f, Tensor qbs, Tensor rest_root) -> Tensor[]");
  m.impl("g_inv", c10::DispatchKey::CPU, TORCH_FN(g_inv));
}
