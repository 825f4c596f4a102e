// Wood's (1994) von Mises-Fisher sampler on S^(p−1), p = 2, 3, 4, in blocks of 256 samples.
//
// The same algorithm and the same cancellation-free formulas as the eager torch
// path (posenet_hybrid/sensors/vmf.py: _propose, _wood_round, _tangent_rows): the
// proposal z = (1 + t)/2 with t the first coordinate of a uniform point on S^(p−1),
// 1 − w = 2bz/((1 − z) + bz), Wood's test written without logarithms,
// u ≤ exp(k0 − κ(1 − w)) · (1 + c1 (1 − w))^(p−1) (the eager form
// log u ≤ k0 − κ(1 − w) + (p−1) log1p(c1 (1 − w)) exponentiated), then √(1 − w²)·v with v
// uniform on S^(p−2), and x = H x₀ (Householder, H e1 = μ). All arithmetic in float64.
// Each block proposes candidates in rounds (the first 10 % more than it needs) until
// it has accepted its samples; the loops over a block's candidates are
// branch-free so that the compiler vectorises them (with -ffast-math, glibc's
// libmvec supplies the vector sin/exp; the loader adds -mavx2 -mfma, and AVX-512's
// 64-bit integer multiplies on 256-bit vectors, where the CPU has them).
//
// Random numbers: splitmix64 (Steele, Lea & Flood 2014) as a counter-based generator,
// word c of block k = mix(seed + (k·2^32 + c + 1)·γ), from a 64-bit seed that the caller
// draws from its torch.Generator: results do not depend on the thread count, blocks
// never share words (a block needs far fewer than 2^32).
//
// Ops (namespace posenet_hybrid_vmf):
//   sample(n, p, two_b, b, neg_kappa, k0, c1, seed, H (p, p) float64, out_float32) -> (n, p)
//       float32 if out_float32 else float64
//   perturb(q (n, 4), two_b, b, neg_kappa, k0, c1, seed) -> (n, 4):
//       q ∘ q_w with q_w ~ vMF(identity) canonicalised to w ≥ 0, result canonicalised to w ≥ 0
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <type_traits>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace {

constexpr double kTwoPi = 6.283185307179586476925286766559;
constexpr double kPi = 3.141592653589793238462643383279;
constexpr uint64_t kGamma = 0x9e3779b97f4a7c15ULL;
constexpr int kBlock = 256;
constexpr int kMaxCand = 2 * kBlock;
constexpr double kS32 = 2.3283064365386963e-10;  // 2^-32

inline uint64_t mix(uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

// uniform on the open interval (0, 1) from a signed 32-bit word: (h + 2^31 + 0.5) 2^-32,
// as vmf._uniform does for float64
inline double uni(int32_t h) { return double(h) * kS32 + (0.5 + 0.5 * kS32); }

// cos 2πa from s = sin 2πa: √(1 − s²), negative for a in (1/4, 3/4). One vector sin per
// direction instead of two (GCC has no vector sincos); the absolute error of the cosine
// stays below ~3e-8 even where it is near 0 (there 1 − s² cancels).
inline double cos_from_sin(double s, double a) {
  const double c = std::sqrt(std::max(0.0, 1.0 - s * s));
  return (a > 0.25 && a < 0.75) ? -c : c;
}

struct Wood {
  double two_b, b, neg_kappa, k0, c1;
  int p;
};

// counter-based words of one block: fills 2·count int32 with fresh random bits
struct BlockRng {
  uint64_t base, used = 0;
  void fill(int64_t count, int32_t* dst) {
    uint64_t* d = reinterpret_cast<uint64_t*>(dst);
    for (int64_t j = 0; j < count; ++j) d[j] = mix(base + (used + uint64_t(j) + 1) * kGamma);
    used += uint64_t(count);
  }
};

// m ≤ kBlock samples about e1, components in r0..r3 (r[k][j] for sample j)
inline __attribute__((always_inline)) void draw_block_body(const Wood& wd, uint64_t seed,
                                                           int64_t blk, int m, double* r0,
                                                           double* r1, double* r2, double* r3) {
  alignas(64) int32_t w[3 * kMaxCand + 8];
  alignas(64) double cand[kMaxCand];
  alignas(64) int32_t acc[kMaxCand];
  alignas(64) double keep[kBlock + kMaxCand];
  BlockRng rng{seed + (uint64_t(blk) << 32) * kGamma};
  const int nu = wd.p == 4 ? 3 : 2;  // uniforms per candidate
  const double two_b = wd.two_b, b = wd.b, nk = wd.neg_kappa, k0 = wd.k0, c1 = wd.c1;
  int have = 0;
  double rate = 1.0;
  while (have < m) {
    const int need = m - have;
    int K = std::min(kMaxCand, int(need / rate * 1.1) + 8);
    K = (K + 1) & ~1;
    rng.fill(int64_t(nu) * K / 2, w);
    const int32_t* U = w;
    const int32_t* A = w + K;
    const int32_t* Bw = w + 2 * K;
    if (wd.p == 4) {
      for (int j = 0; j < K; ++j) {
        const double t = std::sin(kTwoPi * uni(Bw[j])) * std::sqrt(1.0 - uni(A[j]));
        const double z = 0.5 + 0.5 * t, omz = 0.5 - 0.5 * t;
        const double o = two_b * z / (omz + b * z), q = 1.0 + c1 * o;
        cand[j] = o;
        acc[j] = uni(U[j]) <= std::exp(k0 + nk * o) * (q * q * q);
      }
    } else if (wd.p == 3) {
      for (int j = 0; j < K; ++j) {
        const double z = uni(A[j]), omz = 1.0 - z;
        const double o = two_b * z / (omz + b * z), q = 1.0 + c1 * o;
        cand[j] = o;
        acc[j] = uni(U[j]) <= std::exp(k0 + nk * o) * (q * q);
      }
    } else {
      for (int j = 0; j < K; ++j) {
        const double c = std::sin(kPi * (uni(A[j]) + 0.5)), s = std::sin(kPi * uni(A[j]));
        const double z = c * c, omz = s * s;
        const double o = two_b * z / (omz + b * z), q = 1.0 + c1 * o;
        cand[j] = o;
        acc[j] = uni(U[j]) <= std::exp(k0 + nk * o) * q;
      }
    }
    const int before = have;  // keep the accepted ones, in order (stream compaction)
    int j = 0;
#if defined(__AVX512F__) && defined(__AVX512VL__)
    for (; j + 4 <= K; j += 4) {
      const __mmask8 k = _mm_cmpneq_epi32_mask(_mm_load_si128(reinterpret_cast<const __m128i*>(acc + j)),
                                               _mm_setzero_si128());
      // compress in a register, then a plain store: the memory form of vcompresspd is
      // microcoded on Zen 4 (tens of cycles); the 4 lanes written past the kept ones stay
      // inside `keep` (have + 4 <= before + K <= kBlock + kMaxCand) and are overwritten later
      _mm256_storeu_pd(keep + have, _mm256_maskz_compress_pd(k, _mm256_load_pd(cand + j)));
      have += __builtin_popcount(unsigned(k));
    }
#endif
    for (; j < K; ++j) {
      keep[have] = cand[j];
      have += acc[j];
    }
    rate = std::max(0.25, double(std::max(have - before, 1)) / K);
  }
  for (int j = 0; j < m; ++j) r0[j] = keep[j];
  // tangent part: √(1 − w²) · v, v uniform on S^(p−2); r0 holds 1 − w until here
  rng.fill(m, w);
  const int32_t* A = w;
  const int32_t* C = w + m;
  if (wd.p == 2) {
    for (int j = 0; j < m; ++j) {
      const double o = r0[j], sc = std::sqrt(o * (2.0 - o));
      r0[j] = 1.0 - o;
      r1[j] = uni(A[j]) < 0.5 ? sc : -sc;
    }
  } else if (wd.p == 3) {
    for (int j = 0; j < m; ++j) {
      const double o = r0[j], sc = std::sqrt(o * (2.0 - o)), ang = kTwoPi * uni(A[j]);
      r0[j] = 1.0 - o;
      const double sn = std::sin(ang), cs = cos_from_sin(sn, uni(A[j]));
      r1[j] = cs * sc;
      r2[j] = sn * sc;
    }
  } else {
    for (int j = 0; j < m; ++j) {
      const double o = r0[j], sc = std::sqrt(o * (2.0 - o)), ang = kTwoPi * uni(A[j]);
      const double c = 2.0 * uni(C[j]) - 1.0, s = std::sqrt(1.0 - c * c) * sc;
      r0[j] = 1.0 - o;
      const double sn = std::sin(ang), cs = cos_from_sin(sn, uni(A[j]));
      r1[j] = cs * s;
      r2[j] = sn * s;
      r3[j] = c * sc;
    }
  }
}

// rows r[0..3][j] → interleaved (w, x, y, z) per sample; returns how many samples it wrote
// (a multiple of 4; the caller writes the rest). 4×4 transposes in AVX registers.
// One block of m <= kBlock samples (rows r0..r3 of the unit vectors, (p, m)). Two builds of the
// same loops: draw_block as the kernel's flags vectorise it (256-bit), draw_block_wide with
// 512-bit vectors where the CPU has AVX-512 (libmvec's 8-lane sin/exp). The two agree to a
// float64 ulp on a few samples in 10^4 (libmvec's 4- and 8-lane functions round differently),
// so float32 results are the same; float64 samples keep the 256-bit build, whose stream made
// the benchmark data (sensors.imu.simulate_imu draws its noise in float64).
void draw_block(const Wood& wd, uint64_t seed, int64_t blk, int m, double* r0, double* r1,
                double* r2, double* r3) {
  draw_block_body(wd, seed, blk, m, r0, r1, r2, r3);
}

#if defined(__AVX512F__)
__attribute__((target("prefer-vector-width=512")))
#endif
void draw_block_wide(const Wood& wd, uint64_t seed, int64_t blk, int m, double* r0, double* r1,
                     double* r2, double* r3) {
  draw_block_body(wd, seed, blk, m, r0, r1, r2, r3);
}

inline int interleave4(const double (*r)[kBlock], int m, double* out) {
  int j = 0;
#if defined(__AVX2__)
  for (; j + 4 <= m; j += 4) {
    const __m256d a = _mm256_load_pd(r[0] + j), b = _mm256_load_pd(r[1] + j);
    const __m256d c = _mm256_load_pd(r[2] + j), d = _mm256_load_pd(r[3] + j);
    const __m256d ab_lo = _mm256_unpacklo_pd(a, b), ab_hi = _mm256_unpackhi_pd(a, b);
    const __m256d cd_lo = _mm256_unpacklo_pd(c, d), cd_hi = _mm256_unpackhi_pd(c, d);
    double* o = out + 4 * j;
    _mm256_storeu_pd(o, _mm256_permute2f128_pd(ab_lo, cd_lo, 0x20));
    _mm256_storeu_pd(o + 4, _mm256_permute2f128_pd(ab_hi, cd_hi, 0x20));
    _mm256_storeu_pd(o + 8, _mm256_permute2f128_pd(ab_lo, cd_lo, 0x31));
    _mm256_storeu_pd(o + 12, _mm256_permute2f128_pd(ab_hi, cd_hi, 0x31));
  }
#endif
  return j;
}

inline int interleave4(const double (*r)[kBlock], int m, float* out) {
  int j = 0;
#if defined(__AVX2__)
  for (; j + 4 <= m; j += 4) {
    __m128 a = _mm256_cvtpd_ps(_mm256_load_pd(r[0] + j)), b = _mm256_cvtpd_ps(_mm256_load_pd(r[1] + j));
    __m128 c = _mm256_cvtpd_ps(_mm256_load_pd(r[2] + j)), d = _mm256_cvtpd_ps(_mm256_load_pd(r[3] + j));
    _MM_TRANSPOSE4_PS(a, b, c, d);
    float* o = out + 4 * j;
    _mm_storeu_ps(o, a);
    _mm_storeu_ps(o + 4, b);
    _mm_storeu_ps(o + 8, c);
    _mm_storeu_ps(o + 12, d);
  }
#endif
  return j;
}

at::Tensor sample(int64_t n, int64_t p, double two_b, double b, double neg_kappa, double k0,
                  double c1, int64_t seed, const at::Tensor& H, bool out_float32) {
  TORCH_CHECK(p >= 2 && p <= 4, "vmf.sample: p must be 2, 3 or 4");
  TORCH_CHECK(n >= 0, "vmf.sample: n must be >= 0");
  TORCH_CHECK(H.dim() == 2 && H.size(0) == p && H.size(1) == p && H.device().is_cpu(),
              "vmf.sample: H must be a (p, p) CPU tensor");
  TORCH_CHECK(H.scalar_type() == at::kDouble, "vmf.sample: H must be float64");
  const Wood wood{two_b, b, neg_kappa, k0, c1, int(p)};
  auto out = at::empty({n, p}, H.options().dtype(out_float32 ? at::kFloat : at::kDouble));
  const auto H64 = H.contiguous();
  const double* h = H64.data_ptr<double>();
  bool identity = true;
  for (int64_t i = 0; i < p; ++i)
    for (int64_t j = 0; j < p; ++j) identity = identity && h[i * p + j] == (i == j ? 1.0 : 0.0);
  const int64_t nblk = (n + kBlock - 1) / kBlock;
  AT_DISPATCH_FLOATING_TYPES(out.scalar_type(), "vmf.sample", [&] {
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, nblk, 16, [&](int64_t k0_, int64_t k1_) {
      alignas(64) double r[4][kBlock];
      for (int64_t k = k0_; k < k1_; ++k) {
        const int m = int(std::min<int64_t>(kBlock, n - k * kBlock));
        (std::is_same<scalar_t, float>::value ? draw_block_wide : draw_block)(
            wood, uint64_t(seed), k, m, r[0], r[1], r[2], r[3]);
        scalar_t* ob = o + k * kBlock * p;
        if (identity) {
          int j = 0;
          if (p == 4) j = interleave4(r, m, ob);
          for (; j < m; ++j)
            for (int64_t c = 0; c < p; ++c) ob[j * p + c] = scalar_t(r[c][j]);
        } else if (p == 4) {  // x = H x₀ row by row (vectorised over the samples), then interleaved
          alignas(64) double hr[4][kBlock];
          for (int c = 0; c < 4; ++c) {
            const double h0 = h[4 * c], h1 = h[4 * c + 1], h2 = h[4 * c + 2], h3 = h[4 * c + 3];
            for (int j = 0; j < m; ++j) {
              double acc = 0.0;
              acc += h0 * r[0][j];
              acc += h1 * r[1][j];
              acc += h2 * r[2][j];
              acc += h3 * r[3][j];
              hr[c][j] = acc;
            }
          }
          int j = interleave4(hr, m, ob);
          for (; j < m; ++j)
            for (int c = 0; c < 4; ++c) ob[j * 4 + c] = scalar_t(hr[c][j]);
        } else {
          for (int j = 0; j < m; ++j) {
            for (int64_t c = 0; c < p; ++c) {
              double acc = 0.0;
              for (int64_t e = 0; e < p; ++e) acc += h[c * p + e] * r[e][j];
              ob[j * p + c] = scalar_t(acc);
            }
          }
        }
      }
    });
  });
  return out;
}

at::Tensor perturb(const at::Tensor& q, double two_b, double b, double neg_kappa, double k0,
                   double c1, int64_t seed) {
  TORCH_CHECK(q.dim() == 2 && q.size(1) == 4 && q.device().is_cpu(),
              "vmf.perturb: q must be a (n, 4) CPU tensor");
  TORCH_CHECK(q.scalar_type() == at::kFloat || q.scalar_type() == at::kDouble,
              "vmf.perturb: q must be float32 or float64");
  const Wood wood{two_b, b, neg_kappa, k0, c1, 4};
  const auto qc = q.contiguous();
  auto out = at::empty_like(qc);
  const int64_t n = q.size(0);
  AT_DISPATCH_FLOATING_TYPES(q.scalar_type(), "vmf.perturb", [&] {
    const scalar_t* qi = qc.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    const int64_t nblk = (n + kBlock - 1) / kBlock;
    at::parallel_for(0, nblk, 16, [&](int64_t k0_, int64_t k1_) {
      alignas(64) double r[4][kBlock];
      for (int64_t k = k0_; k < k1_; ++k) {
       const int m = int(std::min<int64_t>(kBlock, n - k * kBlock));
       (std::is_same<scalar_t, float>::value ? draw_block_wide : draw_block)(
           wood, uint64_t(seed), k, m, r[0], r[1], r[2], r[3]);
       for (int j = 0; j < m; ++j) {
        const int64_t i = k * kBlock + j;
        // noise in the sample dtype, w >= 0 (sample_rotation_noise), then q ∘ q_w (Hamilton)
        scalar_t nw = scalar_t(r[0][j]), nx = scalar_t(r[1][j]), ny = scalar_t(r[2][j]),
                 nz = scalar_t(r[3][j]);
        if (nw < 0) nw = -nw, nx = -nx, ny = -ny, nz = -nz;
        const scalar_t* a = qi + 4 * i;
        scalar_t w = a[0] * nw - a[1] * nx - a[2] * ny - a[3] * nz;
        scalar_t x = a[0] * nx + a[1] * nw + a[2] * nz - a[3] * ny;
        scalar_t y = a[0] * ny - a[1] * nz + a[2] * nw + a[3] * nx;
        scalar_t z = a[0] * nz + a[1] * ny - a[2] * nx + a[3] * nw;
        if (w < 0) w = -w, x = -x, y = -y, z = -z;
        scalar_t* oi = o + 4 * i;
        oi[0] = w, oi[1] = x, oi[2] = y, oi[3] = z;
       }
      }
    });
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_vmf, m) {
  m.def("sample(int n, int p, float two_b, float b, float neg_kappa, float k0, float c1, "
        "int seed, Tensor H, bool out_float32) -> Tensor");
  m.def("perturb(Tensor q, float two_b, float b, float neg_kappa, float k0, float c1, "
        "int seed) -> Tensor");
  m.impl("sample", c10::DispatchKey::CPU, TORCH_FN(sample));
  m.impl("perturb", c10::DispatchKey::CPU, TORCH_FN(perturb));
}
