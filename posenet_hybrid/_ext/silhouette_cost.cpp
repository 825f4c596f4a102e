// Compiled CPU path of posenet_hybrid.observations.likelihoods.SilhouetteCost (thesis Eq. 2.66,
// the lambda_1 E_silh term of Eq. 5.36).
//
// One call evaluates, for every particle (parallel over particles) and every camera, the two
// terms of the eager torch path (likelihoods.py), in the same order of operations where it
// matters for the lookups:
//   forward kinematics (root twist exp, Rodrigues per DoF, product over the tree),
//   block transforms (blend of bone transforms), linearised projection of the block samples
//   (u = u_c + (M0 - u_c M2) d / z_c), grid_sample "nearest" / "border" / align_corners=True
//   lookups in the cost's code map (cell id + dist/2), the model -> image mean distance, and the
//   image -> model coverage of the observed cells by the splatted samples, dilated over
//   `levels` chessboard rings.
// Geometry runs in double whatever the input dtype; the map values are read in the input's
// dtype (float32 or float64), as the eager path reads them. With AVX2, float32 samples run the
// 8 particles of a chunk as vector lanes (block_samples<float>); lookups are scalar loads.
//
// Registered as torch.ops.posenet_hybrid_silhouette_cost.silhouette_terms (CPU). Built on
// first use by posenet_hybrid._ext.load("silhouette_cost").

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <thread>
#include <vector>

#ifdef __AVX2__
#include <immintrin.h>
#endif

namespace {

using at::Tensor;

// 3x3 row-major helpers -----------------------------------------------------------------------
inline void mm3(const double* A, const double* B, double* C) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

inline void mv3(const double* A, const double* v, double* out) {
  for (int i = 0; i < 3; ++i) out[i] = A[3 * i] * v[0] + A[3 * i + 1] * v[1] + A[3 * i + 2] * v[2];
}


struct Tables {
  // kinematics
  int64_t D, n_dofs, n_joints, dof_width, n_bones;
  const double *K, *K2;               // (n, 9) hat(axis), hat(axis)^2
  const int64_t* joint_dofs;          // (JA, width) DoF indices in product order, -1 padding
  const int64_t* joint_parent;        // (JA,) index of the parent in processing order, -1 root
  const double* joint_offset;         // (JA, 3) offset from the parent (root: rest position)
  const int64_t* bone_anchor;         // (nb,) processing-order index of the bone's anchor joint
  const double *bone_offset, *bone_rest;  // (nb, 3)
  // blocks
  int64_t nblk, k, n_mix, splat;
  const int64_t* block_bones;         // (nblk, n_mix), -1 padding
  const double* block_blend;          // (nblk, n_mix)
  const double* block_center;         // (nblk, 3)
  const double* block_offsets;        // (nblk, 3, k) structure of arrays
  const double* sample_w;             // (nblk, k)
  // cameras and maps
  int64_t C, Hr, Wr, NC, M, Hg, NW, levels;
  const double* proj;                 // (C, 3, 4) normalised projections
  const int32_t* cell_lut;            // (C * NC,) code cell id -> bit of the occupancy grid
  const int32_t* obs_cells;           // (C, M) bits of the observed cells
  const double* obs_w;                // (C, M) their weights (0 for padding)
};

// Block transforms (nblk, 12) of one pose: [R | t] rows, as SilhouetteCost._block_transforms.
void block_transforms(const Tables& T, const double* x, double* Rd, double* Rj, double* pj,
                      double* G, double* Gb) {
  // root: se3.exp of the twist (v, w), coefficients as so3.theta_coefficients (float64 branch)
  const double* v = x;
  const double* w = x + 3;
  const double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  double A, B, Cc;
  if (th2 < 1e-6) {
    A = 1 - th2 / 6 + th2 * th2 / 120;
    B = 0.5 - th2 / 24 + th2 * th2 / 720;
    Cc = 1.0 / 6 - th2 / 120 + th2 * th2 / 5040;
  } else {
    const double t = std::sqrt(th2), s = std::sin(t), c = std::cos(t);
    A = s / t;
    B = (1 - c) / th2;
    Cc = (t - s) / (th2 * t);
  }
  const double W[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  double R0[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const double W2 = w[i] * w[j] - (i == j ? th2 : 0.0);
      R0[3 * i + j] = (i == j ? 1.0 : 0.0) + A * W[3 * i + j] + B * W2;
    }
  const double wv[3] = {w[1] * v[2] - w[2] * v[1], w[2] * v[0] - w[0] * v[2],
                        w[0] * v[1] - w[1] * v[0]};
  const double wwv[3] = {w[1] * wv[2] - w[2] * wv[1], w[2] * wv[0] - w[0] * wv[2],
                         w[0] * wv[1] - w[1] * wv[0]};
  double t0[3];
  for (int i = 0; i < 3; ++i) t0[i] = v[i] + B * wv[i] + Cc * wwv[i];
  // DoF rotations (Rodrigues with precomputed hat, hat^2)
  for (int64_t i = 0; i < T.n_dofs; ++i) {
    const double th = x[6 + i], s = std::sin(th), c1 = 1 - std::cos(th);
    const double* K = T.K + 9 * i;
    const double* K2 = T.K2 + 9 * i;
    double* R = Rd + 9 * i;
    for (int e = 0; e < 9; ++e) R[e] = (e % 4 == 0 ? 1.0 : 0.0) + s * K[e] + c1 * K2[e];
  }
  // joints in processing (tree level) order
  double Rl[9], tmp[9];
  for (int64_t j = 0; j < T.n_joints; ++j) {
    bool first = true;
    for (int64_t q = 0; q < T.dof_width; ++q) {
      const int64_t d = T.joint_dofs[j * T.dof_width + q];
      if (d < 0) break;
      if (first) {
        std::memcpy(Rl, Rd + 9 * d, sizeof(Rl));
        first = false;
      } else {
        mm3(Rl, Rd + 9 * d, tmp);
        std::memcpy(Rl, tmp, sizeof(Rl));
      }
    }
    const int64_t par = T.joint_parent[j];
    const double* Rp = par < 0 ? R0 : Rj + 9 * par;
    const double* pp = par < 0 ? t0 : pj + 3 * par;
    double off[3];
    mv3(Rp, T.joint_offset + 3 * j, off);
    for (int i = 0; i < 3; ++i) pj[3 * j + i] = off[i] + pp[i];
    if (first)
      std::memcpy(Rj + 9 * j, Rp, sizeof(double) * 9);
    else
      mm3(Rp, Rl, Rj + 9 * j);
  }
  // bones: R_b = R_anchor, t_b = R_a (q_b - q_a) + q'_a - R_a q_b
  for (int64_t b = 0; b < T.n_bones; ++b) {
    const int64_t a = T.bone_anchor[b];
    const double* R = Rj + 9 * a;
    double p[3], Rq[3];
    mv3(R, T.bone_offset + 3 * b, p);
    mv3(R, T.bone_rest + 3 * b, Rq);
    double* g = G + 12 * b;
    for (int i = 0; i < 3; ++i) {
      g[4 * i] = R[3 * i];
      g[4 * i + 1] = R[3 * i + 1];
      g[4 * i + 2] = R[3 * i + 2];
      g[4 * i + 3] = p[i] + pj[3 * a + i] - Rq[i];
    }
  }
  // blocks: blend of bone transforms (linear blend skinning, Eq. 2.60)
  for (int64_t j = 0; j < T.nblk; ++j) {
    double* g = Gb + 12 * j;
    for (int e = 0; e < 12; ++e) g[e] = 0;
    for (int64_t m = 0; m < T.n_mix; ++m) {
      const int64_t b = T.block_bones[j * T.n_mix + m];
      if (b < 0) break;
      const double wb = T.block_blend[j * T.n_mix + m];
      const double* gb = G + 12 * b;
      for (int e = 0; e < 12; ++e) g[e] += wb * gb[e];
    }
  }
}

constexpr int64_t kChunk = 8;   // particles per chunk (the lanes of the per-block set-up)

// Sum over samples s < kp (a multiple of 4) of w[s] * frac(map[idx[s]]): the model -> image
// distances (the code map stores cell id + distance / 2). Scalar loads in 4 lanes: on CPUs
// with the gather-data-sampling microcode (Skylake to Ice Lake) one 8-lane vgatherdps costs
// about 6x the 8 scalar loads it replaces.
template <typename scalar_t>
inline double gather_sum(const scalar_t* map, const int32_t* idx, const scalar_t* w, int64_t kp) {
  scalar_t acc[4] = {0, 0, 0, 0};
  for (int64_t s = 0; s < kp; s += 4)
    for (int l = 0; l < 4; ++l) {
      const scalar_t cv = map[idx[s + l]];
      acc[l] += w[s + l] * (cv - std::trunc(cv));
    }
  return (static_cast<double>(acc[0]) + acc[1]) + (static_cast<double>(acc[2]) + acc[3]);
}

// Nearest integer, ties to even (grid_sample's nearbyint), for x in [0, 2^22): adding and
// subtracting 1.5 * 2^(mantissa bits) rounds in the default rounding mode (no -ffast-math, so
// the compiler keeps the pair; it vectorises, unlike a call to nearbyint).
inline float round_half_even(float x) { return (x + 12582912.0f) - 12582912.0f; }
inline double round_half_even(double x) { return (x + 6755399441055744.0) - 6755399441055744.0; }

// Linearised projection of one block about its centre ce (3,) for the kChunk particles of a
// chunk, block transforms g (12, kChunk) ([R | t] rows, particles innermost), camera P (3, 4):
// coef (8, kChunk), rows a0..a3, b0..b3 with u = a0 x + a1 y + a2 z + a3 for a block offset
// (x, y, z) (v likewise): u_c + (M0 - u_c M2) d / z_c. Four particles per GCC vector (the same
// expressions as one double at a time).
typedef double v4d __attribute__((vector_size(32)));

inline void block_projection(const double* __restrict P, const double* __restrict ce,
                             const double* __restrict g, double* __restrict coef) {
  using V = v4d;
  constexpr int64_t L = kChunk, W = sizeof(V) / sizeof(double);
  static_assert(L % W == 0, "chunks of whole 4-particle vectors");
  const double P00 = P[0], P01 = P[1], P02 = P[2], P03 = P[3], P10 = P[4], P11 = P[5],
               P12 = P[6], P13 = P[7], P20 = P[8], P21 = P[9], P22 = P[10], P23 = P[11];
  const double ce0 = ce[0], ce1 = ce[1], ce2 = ce[2];
  auto ld = [&](int e, int64_t p) {
    V r;
    std::memcpy(&r, g + e * L + p, sizeof(r));
    return r;
  };
  for (int64_t p = 0; p < L; p += W) {
    const V r00 = ld(0, p), r01 = ld(1, p), r02 = ld(2, p), t0 = ld(3, p);
    const V r10 = ld(4, p), r11 = ld(5, p), r12 = ld(6, p), t1 = ld(7, p);
    const V r20 = ld(8, p), r21 = ld(9, p), r22 = ld(10, p), t2 = ld(11, p);
    const V X0 = r00 * ce0 + r01 * ce1 + r02 * ce2 + t0;
    const V X1 = r10 * ce0 + r11 * ce1 + r12 * ce2 + t1;
    const V X2 = r20 * ce0 + r21 * ce1 + r22 * ce2 + t2;
    const V M00 = P00 * r00 + P01 * r10 + P02 * r20, M01 = P00 * r01 + P01 * r11 + P02 * r21,
              M02 = P00 * r02 + P01 * r12 + P02 * r22;
    const V M10 = P10 * r00 + P11 * r10 + P12 * r20, M11 = P10 * r01 + P11 * r11 + P12 * r21,
              M12 = P10 * r02 + P11 * r12 + P12 * r22;
    const V M20 = P20 * r00 + P21 * r10 + P22 * r20, M21 = P20 * r01 + P21 * r11 + P22 * r21,
              M22 = P20 * r02 + P21 * r12 + P22 * r22;
    const V h0 = P00 * X0 + P01 * X1 + P02 * X2 + P03;
    const V h1 = P10 * X0 + P11 * X1 + P12 * X2 + P13;
    const V h2 = P20 * X0 + P21 * X1 + P22 * X2 + P23;
    const V zmin = V{} + 0.05;
    const V ih = 1.0 / (h2 < zmin ? zmin : h2);
    const V uc = h0 * ih, vc = h1 * ih, ui = uc * ih, vi = vc * ih;
    const V rows[8] = {M00 * ih - ui * M20, M01 * ih - ui * M21, M02 * ih - ui * M22, uc,
                         M10 * ih - vi * M20, M11 * ih - vi * M21, M12 * ih - vi * M22, vc};
    for (int e = 0; e < 8; ++e) std::memcpy(coef + e * L + p, &rows[e], sizeof(V));
  }
}

// The samples of one block for the n particles of a chunk, whose linearised projections are
// coef (8, kChunk) (rows a0..a3, b0..b3: u = a0 x + a1 y + a2 z + a3, v likewise): adds each
// particle's weighted model -> image distance to m2[p] and splats its first `splat` samples
// into its occupancy bitmap, bits (words, kChunk), column p. Particle by particle, sample innermost (the
// float64 reference path, and float32 without AVX2).
template <typename scalar_t>
inline void block_samples(const Tables& T, const scalar_t* __restrict map,
                          const double* __restrict coef, int64_t n,
                          const scalar_t* __restrict ox, const scalar_t* __restrict ws,
                          uint64_t* __restrict bits, int32_t* __restrict idx,
                          double* __restrict m2) {
  constexpr int64_t L = kChunk;
  const int64_t kp = T.k, splat = T.splat;
  const int32_t Wr = static_cast<int32_t>(T.Wr);
  const scalar_t sx = static_cast<scalar_t>(T.Wr - 1) / 2, sy = static_cast<scalar_t>(T.Hr - 1) / 2;
  const scalar_t xmax = static_cast<scalar_t>(T.Wr - 1), ymax = static_cast<scalar_t>(T.Hr - 1);
  const scalar_t* __restrict oy = ox + kp;
  const scalar_t* __restrict oz = oy + kp;
  const int32_t* __restrict lut = T.cell_lut;
  for (int64_t p = 0; p < n; ++p) {
    const scalar_t a0 = static_cast<scalar_t>(coef[p]), a1 = static_cast<scalar_t>(coef[L + p]),
                   a2 = static_cast<scalar_t>(coef[2 * L + p]),
                   a3 = static_cast<scalar_t>(coef[3 * L + p]);
    const scalar_t b0 = static_cast<scalar_t>(coef[4 * L + p]),
                   b1 = static_cast<scalar_t>(coef[5 * L + p]),
                   b2 = static_cast<scalar_t>(coef[6 * L + p]),
                   b3 = static_cast<scalar_t>(coef[7 * L + p]);
    for (int64_t s = 0; s < kp; ++s) {
      const scalar_t u = ox[s] * a0 + oy[s] * a1 + oz[s] * a2 + a3;
      const scalar_t v = ox[s] * b0 + oy[s] * b1 + oz[s] * b2 + b3;
      scalar_t X = (u + 1) * sx, Y = (v + 1) * sy;
      X = X > 0 ? X : 0;
      X = X < xmax ? X : xmax;
      Y = Y > 0 ? Y : 0;
      Y = Y < ymax ? Y : ymax;
      idx[s] = static_cast<int32_t>(round_half_even(Y)) * Wr +
               static_cast<int32_t>(round_half_even(X));
    }
    m2[p] += gather_sum(map, idx, ws, kp);
    for (int64_t s = 0; s < splat; ++s) {
      const int32_t bit = lut[static_cast<int32_t>(map[idx[s]])];
      bits[(bit >> 6) * L + p] |= uint64_t(1) << (bit & 63);
    }
  }
}

#ifdef __AVX2__
// float32 with AVX2: the particles of the chunk are the 8 lanes, samples the loop. The same
// expressions per sample as the scalar path (fused multiply-adds, ties-to-even rounding, the
// border clamp; a NaN coordinate clamps to 0 as there), so a lookup differs from it only where
// float32 rounding of a coordinate lands on the other side of a pixel boundary. Lanes p >= n
// (the last chunk) compute on stale but finite transforms and are never stored.
template <>
inline void block_samples<float>(const Tables& T, const float* __restrict map,
                                 const double* __restrict coef, int64_t n,
                                 const float* __restrict ox, const float* __restrict ws,
                                 uint64_t* __restrict bits, int32_t* /* idx: unused */,
                                 double* __restrict m2) {
  static_assert(kChunk == 8, "one AVX2 float lane per particle of a chunk");
  constexpr int64_t L = kChunk;
  const int64_t kp = T.k, splat = T.splat;
  const float* __restrict oy = ox + kp;
  const float* __restrict oz = oy + kp;
  auto lanes = [&](int r) {                 // row r of coef as 8 floats
    const __m128 lo = _mm256_cvtpd_ps(_mm256_loadu_pd(coef + r * L));
    const __m128 hi = _mm256_cvtpd_ps(_mm256_loadu_pd(coef + r * L + 4));
    return _mm256_insertf128_ps(_mm256_castps128_ps256(lo), hi, 1);
  };
  const __m256 a0 = lanes(0), a1 = lanes(1), a2 = lanes(2), a3 = lanes(3);
  const __m256 b0 = lanes(4), b1 = lanes(5), b2 = lanes(6), b3 = lanes(7);
  const __m256 one = _mm256_set1_ps(1.0f), zero = _mm256_setzero_ps();
  const __m256 sx = _mm256_set1_ps(static_cast<float>(T.Wr - 1) / 2);
  const __m256 sy = _mm256_set1_ps(static_cast<float>(T.Hr - 1) / 2);
  const __m256 xmax = _mm256_set1_ps(static_cast<float>(T.Wr - 1));
  const __m256 ymax = _mm256_set1_ps(static_cast<float>(T.Hr - 1));
  const __m256i wr = _mm256_set1_epi32(static_cast<int32_t>(T.Wr));
  constexpr int kRound = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
  constexpr int kTrunc = _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC;
  __m256 acc = _mm256_setzero_ps();
  alignas(32) int32_t ids[8];
  for (int64_t s = 0; s < kp; ++s) {
    const __m256 x = _mm256_set1_ps(ox[s]), y = _mm256_set1_ps(oy[s]), z = _mm256_set1_ps(oz[s]);
    // u = ((x a0 + y a1) + z a2) + a3 with the scalar path's contractions
    const __m256 u = _mm256_add_ps(_mm256_fmadd_ps(z, a2, _mm256_fmadd_ps(y, a1, _mm256_mul_ps(x, a0))), a3);
    const __m256 v = _mm256_add_ps(_mm256_fmadd_ps(z, b2, _mm256_fmadd_ps(y, b1, _mm256_mul_ps(x, b0))), b3);
    __m256 X = _mm256_mul_ps(_mm256_add_ps(u, one), sx), Y = _mm256_mul_ps(_mm256_add_ps(v, one), sy);
    X = _mm256_min_ps(_mm256_max_ps(X, zero), xmax);   // max_ps(NaN, 0) = 0, as X > 0 ? X : 0
    Y = _mm256_min_ps(_mm256_max_ps(Y, zero), ymax);
    const __m256i id = _mm256_add_epi32(
        _mm256_mullo_epi32(_mm256_cvttps_epi32(_mm256_round_ps(Y, kRound)), wr),
        _mm256_cvttps_epi32(_mm256_round_ps(X, kRound)));
    _mm256_store_si256(reinterpret_cast<__m256i*>(ids), id);
    // scalar loads, not vgatherdps; the vector built in registers (scalar stores read back as
    // one vector would miss store-to-load forwarding)
    const __m256 cv = _mm256_setr_ps(map[ids[0]], map[ids[1]], map[ids[2]], map[ids[3]],
                                     map[ids[4]], map[ids[5]], map[ids[6]], map[ids[7]]);
    acc = _mm256_fmadd_ps(_mm256_set1_ps(ws[s]), _mm256_sub_ps(cv, _mm256_round_ps(cv, kTrunc)), acc);
    if (s < splat) {
      for (int64_t p = 0; p < n; ++p) {
        const int32_t bit = T.cell_lut[static_cast<int32_t>(map[ids[p]])];
        bits[(bit >> 6) * L + p] |= uint64_t(1) << (bit & 63);
      }
    }
  }
  alignas(32) float sums[8];
  _mm256_store_ps(sums, acc);
  for (int64_t p = 0; p < n; ++p) m2[p] += static_cast<double>(sums[p]);
}
#endif

// Terms of a chunk of n <= kChunk particles with block transforms Gb (nblk, 12, kChunk),
// camera by camera and block by block, particles innermost: the samples of one block of similar
// poses fall on nearby pixels, so the code map stays in cache across the chunk.
template <typename scalar_t>
void chunk_terms(const Tables& T, const scalar_t* __restrict code, const double* __restrict Gb,
                 int64_t n, const scalar_t* __restrict offs, const scalar_t* __restrict wts,
                 uint64_t* __restrict bits, uint64_t* __restrict tmp, double* __restrict coef,
                 double* __restrict m2, int32_t* __restrict idx, scalar_t* __restrict m2i_out,
                 scalar_t* __restrict i2m_out) {
  const int64_t kp = T.k, HW = T.Hr * T.Wr, nblk = T.nblk, C = T.C;
  const int64_t NW = T.NW, nwords = T.Hg * NW, M = T.M;
  constexpr int64_t L = kChunk;
  for (int64_t c = 0; c < C; ++c) {
    const scalar_t* __restrict map = code + c * HW;
    std::memset(bits, 0, sizeof(uint64_t) * static_cast<size_t>(L * nwords));
    for (int64_t p = 0; p < n; ++p) m2[p] = 0;
    for (int64_t j = 0; j < nblk; ++j) {
      block_projection(T.proj + 12 * c, T.block_center + 3 * j, Gb + 12 * L * j, coef);
      const scalar_t* __restrict ox = offs + 3 * kp * j;
      const scalar_t* __restrict ws = wts + kp * j;
      block_samples(T, map, coef, n, ox, ws, bits, idx, m2);
    }
    // image -> model: observed cells covered within l - 1 cells (chessboard), l = 1..levels;
    // the chunk's particles innermost in every loop (vectorised over them)
    const int32_t* __restrict oc = T.obs_cells + c * M;
    const double* __restrict ow = T.obs_w + c * M;
    double cov[L] = {};
    for (int64_t l = 0; l < T.levels; ++l) {
      if (l > 0) {              // dilate by one cell: along the rows, then across them
        for (int64_t y = 0; y < T.Hg; ++y)
          for (int64_t col = 0; col < NW; ++col) {
            const uint64_t* cw = bits + (y * NW + col) * L;
            uint64_t* tw = tmp + (y * NW + col) * L;
            for (int64_t p = 0; p < L; ++p) {
              const uint64_t lo = col > 0 ? cw[p - L] >> 63 : 0;
              const uint64_t hi = col + 1 < NW ? cw[p + L] << 63 : 0;
              tw[p] = cw[p] | (cw[p] << 1) | (cw[p] >> 1) | lo | hi;
            }
          }
        for (int64_t w = 0; w < nwords; ++w)
          for (int64_t p = 0; p < L; ++p)
            bits[w * L + p] = tmp[w * L + p] | (w >= NW ? tmp[(w - NW) * L + p] : 0) |
                              (w + NW < nwords ? tmp[(w + NW) * L + p] : 0);
      }
      for (int64_t o = 0; o < M; ++o) {
        const uint64_t* cw = bits + static_cast<int64_t>(oc[o] >> 6) * L;
        const int sh = oc[o] & 63;
        const double wo = ow[o];
        uint64_t wbits;                 // branch-free select: w where the bit is set, +0.0 else
        std::memcpy(&wbits, &wo, sizeof(wbits));
        for (int64_t p = 0; p < L; ++p) {
          const uint64_t sel = wbits & (uint64_t(0) - ((cw[p] >> sh) & 1));
          double add;
          std::memcpy(&add, &sel, sizeof(add));
          cov[p] += add;
        }
      }
    }
    for (int64_t p = 0; p < n; ++p) {
      m2i_out[p * C + c] = static_cast<scalar_t>(std::min(1.0, std::max(0.0, 2 * m2[p])));
      i2m_out[p * C + c] = static_cast<scalar_t>(
          std::min(1.0, std::max(0.0, 1 - cov[p] / static_cast<double>(T.levels))));
    }
  }
}

void check(bool ok, const char* what) { TORCH_CHECK(ok, "silhouette_terms: ", what); }

const double* f64(const Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kDouble && t.is_contiguous(),
              "silhouette_terms: ", name, " must be a contiguous float64 CPU tensor");
  return t.data_ptr<double>();
}

const int64_t* i64(const Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kLong && t.is_contiguous(),
              "silhouette_terms: ", name, " must be a contiguous int64 CPU tensor");
  return t.data_ptr<int64_t>();
}

const int32_t* i32(const Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kInt && t.is_contiguous(),
              "silhouette_terms: ", name, " must be a contiguous int32 CPU tensor");
  return t.data_ptr<int32_t>();
}

std::tuple<Tensor, Tensor> silhouette_terms(
    const Tensor& x_in, const Tensor& dof_K, const Tensor& dof_K2, const Tensor& joint_dofs,
    const Tensor& joint_parent, const Tensor& joint_offset, const Tensor& bone_anchor,
    const Tensor& bone_offset, const Tensor& bone_rest, const Tensor& block_bones,
    const Tensor& block_blend, const Tensor& block_center, const Tensor& block_offsets,
    const Tensor& sample_w, const Tensor& proj, const Tensor& code_in, const Tensor& cell_lut,
    const Tensor& obs_cells, const Tensor& obs_w, int64_t grid_h, int64_t grid_w, int64_t splat,
    int64_t levels) {
  check(x_in.dim() == 2, "x must be (B, D)");
  check(x_in.device().is_cpu() && code_in.device().is_cpu(), "x and code must be CPU tensors");
  check(x_in.scalar_type() == code_in.scalar_type(), "x and code must have one dtype");
  check(x_in.scalar_type() == at::kFloat || x_in.scalar_type() == at::kDouble,
        "x must be float32 or float64");
  check(levels >= 1 && levels < 128, "levels must be in [1, 127]");
  const Tensor x = x_in.contiguous(), code = code_in.contiguous();
  Tables T;
  T.D = x.size(1);
  T.n_dofs = dof_K.size(0);
  check(T.D == 6 + T.n_dofs, "x must have 6 + n_dofs columns");
  T.K = f64(dof_K, "dof_K");
  T.K2 = f64(dof_K2, "dof_K2");
  check(joint_dofs.dim() == 2, "joint_dofs must be (J, width)");
  T.n_joints = joint_dofs.size(0);
  T.dof_width = joint_dofs.size(1);
  T.joint_dofs = i64(joint_dofs, "joint_dofs");
  T.joint_parent = i64(joint_parent, "joint_parent");
  T.joint_offset = f64(joint_offset, "joint_offset");
  T.n_bones = bone_anchor.size(0);
  T.bone_anchor = i64(bone_anchor, "bone_anchor");
  T.bone_offset = f64(bone_offset, "bone_offset");
  T.bone_rest = f64(bone_rest, "bone_rest");
  check(block_bones.dim() == 2 && block_offsets.dim() == 3, "block tables have wrong ranks");
  T.nblk = block_bones.size(0);
  T.n_mix = block_bones.size(1);
  T.k = block_offsets.size(2);
  check(T.k % 4 == 0, "block_offsets must have a multiple of 4 samples per block (padding)");
  T.splat = std::min<int64_t>(splat, T.k);
  T.block_bones = i64(block_bones, "block_bones");
  T.block_blend = f64(block_blend, "block_blend");
  T.block_center = f64(block_center, "block_center");
  T.block_offsets = f64(block_offsets, "block_offsets");
  T.sample_w = f64(sample_w, "sample_w");
  check(code.dim() == 3 && proj.dim() == 3, "code must be (C, Hr, Wr) and proj (C, 3, 4)");
  T.C = code.size(0);
  T.Hr = code.size(1);
  T.Wr = code.size(2);
  T.proj = f64(proj, "proj");
  T.NC = cell_lut.numel() / std::max<int64_t>(T.C, 1);
  T.cell_lut = i32(cell_lut, "cell_lut");
  check(obs_cells.dim() == 2 && obs_cells.size(0) == T.C, "obs_cells must be (C, M)");
  T.M = obs_cells.size(1);
  T.obs_cells = i32(obs_cells, "obs_cells");
  T.obs_w = f64(obs_w, "obs_w");
  check(grid_h >= 1 && grid_w >= 1, "grid_h and grid_w must be >= 1");
  T.Hg = grid_h;
  T.NW = (grid_w + 63) / 64;
  T.levels = levels;
  // the op trusts its tables' contents; the Python side builds them (silhouette_compiled.py)
  const int64_t B = x.size(0);
  Tensor m2i = at::empty({B, T.C}, x.options());
  Tensor i2m = at::empty({B, T.C}, x.options());
  if (B == 0) return {m2i, i2m};
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "silhouette_terms", [&] {
    const scalar_t* xp = x.data_ptr<scalar_t>();
    const scalar_t* cp = code.data_ptr<scalar_t>();
    scalar_t* mp = m2i.data_ptr<scalar_t>();
    scalar_t* ip = i2m.data_ptr<scalar_t>();
    const int64_t chunk = kChunk, kp = T.k;
    // samples in the dtype of the map (float32 maps: float32 projections, as the eager path)
    std::vector<scalar_t> offs(T.nblk * 3 * kp), wts(T.nblk * kp);
    for (int64_t i = 0; i < T.nblk * 3 * kp; ++i) offs[i] = static_cast<scalar_t>(T.block_offsets[i]);
    for (int64_t i = 0; i < T.nblk * kp; ++i) wts[i] = static_cast<scalar_t>(T.sample_w[i]);
    const int64_t n_chunks = (B + chunk - 1) / chunk;
    const int64_t n_helpers = std::min<int64_t>(at::get_num_threads(), n_chunks) - 1;
    // Chunks of particles are pulled from a shared counter by this thread and by
    // n_helpers tasks on torch's inter-op pool. This thread waits only for chunks a helper
    // has claimed, never for a helper to start: on a busy machine a descheduled helper simply
    // gets no work (an OpenMP region would wait for it at its closing barrier). A helper that
    // starts after the call returned finds no chunk left and touches nothing but `state`.
    struct State {
      std::atomic<int64_t> next{0}, done{0};
    };
    auto state = std::make_shared<State>();
    auto work = [&, state, n_chunks]() {
      int64_t ch = state->next.fetch_add(1);
      if (ch >= n_chunks) return;
      std::vector<double> xd(T.D), Rd(9 * std::max<int64_t>(T.n_dofs, 1)), Rj(9 * T.n_joints),
          pj(3 * T.n_joints), G(12 * T.n_bones), Gp(12 * T.nblk), Gb(chunk * 12 * T.nblk, 0.0),
          coef(8 * chunk), m2(chunk);
      std::vector<uint64_t> bits(chunk * T.Hg * T.NW), tmp(chunk * T.Hg * T.NW);
      std::vector<int32_t> idx(kp);
      for (; ch < n_chunks; ch = state->next.fetch_add(1)) {
        const int64_t p0 = ch * chunk, n = std::min(B, p0 + chunk) - p0;
        for (int64_t p = 0; p < n; ++p) {
          for (int64_t d = 0; d < T.D; ++d) xd[d] = static_cast<double>(xp[(p0 + p) * T.D + d]);
          block_transforms(T, xd.data(), Rd.data(), Rj.data(), pj.data(), G.data(), Gp.data());
          for (int64_t e = 0; e < 12 * T.nblk; ++e) Gb[e * chunk + p] = Gp[e];
        }
        chunk_terms<scalar_t>(T, cp, Gb.data(), n, offs.data(), wts.data(), bits.data(),
                              tmp.data(), coef.data(), m2.data(), idx.data(), mp + p0 * T.C,
                              ip + p0 * T.C);
        state->done.fetch_add(1, std::memory_order_release);
      }
    };
    for (int64_t h = 0; h < n_helpers; ++h) at::launch(work);
    work();
    while (state->done.load(std::memory_order_acquire) < n_chunks) std::this_thread::yield();
  });
  return {m2i, i2m};
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_silhouette_cost, m) {
  m.def(
      "silhouette_terms(Tensor x, Tensor dof_K, Tensor dof_K2, Tensor joint_dofs, "
      "Tensor joint_parent, Tensor joint_offset, Tensor bone_anchor, Tensor bone_offset, "
      "Tensor bone_rest, Tensor block_bones, Tensor block_blend, Tensor block_center, "
      "Tensor block_offsets, Tensor sample_w, Tensor proj, Tensor code, Tensor cell_lut, "
      "Tensor obs_cells, Tensor obs_w, int grid_h, int grid_w, int splat, int levels) "
      "-> (Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(posenet_hybrid_silhouette_cost, CPU, m) { m.impl("silhouette_terms", &silhouette_terms); }
