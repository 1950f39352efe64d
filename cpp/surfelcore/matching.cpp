// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Compiled with -ffp-contract=off (CMakeLists.txt): the baseline and AVX2 clones then round the
// exponential's polynomial alike, so a machine's matches do not depend on which clone it runs;
// and with -fno-trapping-math, without which GCC vectorises no float-to-int conversion (the
// exponential's 2^k; nothing here reads the floating-point exception flags).
#include "surfelcore/matching.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <vector>

#include "surfelcore/simd.hpp"

namespace surfelcore {

namespace {

/// exp(x) for x <= 0 (a score minus its maximum), branch-free so that loops over it vectorise:
/// Cody-Waite reduction to r in [-ln2/2, ln2/2], Cephes' polynomial, 2^k from the exponent
/// bits. Below -87 (exp < 1.7e-38, nothing beside a maximum's 1), and for NaN, it returns
/// exp(-87): callers add `poison` to carry NaN and infinite scores into their sums.
inline float exp_nonpositive(float input) {
  const float x = input >= -87.0f ? input : -87.0f;
  const float y = x * 1.44269504088896341f;
  const int k = static_cast<int>(y - 0.5f);  // round to nearest for y <= 0 (truncation)
  const float kf = static_cast<float>(k);
  const float r = (x - kf * 0.693359375f) - kf * -2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * (r * r) + r + 1.0f;
  const std::int32_t bits = (k + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

inline double exp_nonpositive(double x) { return std::exp(x); }

/// 0 for a finite score, NaN for a NaN or infinite one: added to each exponential, so that such
/// a score makes its row's and column's normalisers NaN (and the pose NaN, which register
/// refuses) rather than vanish into a clamped exponential.
template <typename T>
inline T poison(T score) {
  return score - score;
}

/// out[j] = exp(in[j] - shift) (+ poison): a row minus its maximum.
SURFELCORE_SIMD_CLONES void exp_minus(const float* in, float shift, std::size_t n, float* out) {
  for (std::size_t j = 0; j < n; ++j) out[j] = exp_nonpositive(in[j] - shift) + poison(in[j]);
}
void exp_minus(const double* in, double shift, std::size_t n, double* out) {
  for (std::size_t j = 0; j < n; ++j) out[j] = exp_nonpositive(in[j] - shift) + poison(in[j]);
}

/// sum[j] += exp(in[j] - shift[j]) (+ poison): a row's run of columns minus their maxima.
SURFELCORE_SIMD_CLONES void add_exp_minus(const float* in, const float* shift, std::size_t n,
                                          float* sum) {
  for (std::size_t j = 0; j < n; ++j) sum[j] += exp_nonpositive(in[j] - shift[j]) + poison(in[j]);
}
void add_exp_minus(const double* in, const double* shift, std::size_t n, double* sum) {
  for (std::size_t j = 0; j < n; ++j) sum[j] += exp_nonpositive(in[j] - shift[j]) + poison(in[j]);
}

/// A row's sum in 8 interleaved partial sums, added pairwise at the end: a fixed order.
template <typename T>
T lane_sum(const T* v, std::size_t n) {
  T lanes[8] = {};
  std::size_t j = 0;
  for (; j + 8 <= n; j += 8) {
    for (int l = 0; l < 8; ++l) lanes[l] += v[j + l];
  }
  for (int l = 0; j < n; ++j, ++l) lanes[l] += v[j];
  return ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5])) +
         ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]));
}

/// The first index of the maximum of out[j] = 2 row[j] - shift[j] (written to `out`).
template <typename T>
std::size_t first_argmax(const T* row, const T* shift, std::size_t n, T* out) {
  for (std::size_t j = 0; j < n; ++j) out[j] = T(2) * row[j] - shift[j];
  const T top = simd::lane_max(out, n);
  for (std::size_t j = 0; j < n; ++j) {
    if (out[j] == top) return j;
  }
  return 0;  // NaN everywhere: unspecified (the normalisers are NaN)
}

/// cmax[j] = max(cmax[j], row[j]).
template <typename T>
void running_max(const T* row, std::size_t n, T* cmax) {
  for (std::size_t j = 0; j < n; ++j) cmax[j] = row[j] > cmax[j] ? row[j] : cmax[j];
}

/// Row i's bid for each column's best row: where 2 row[j] - shift beats top[j], it takes it.
template <typename T>
void running_argmax(const T* row, T shift, std::int32_t i, std::size_t n, T* top,
                    std::int32_t* best) {
  for (std::size_t j = 0; j < n; ++j) {
    const T v = T(2) * row[j] - shift;
    const bool beats = v > top[j];
    top[j] = beats ? v : top[j];
    best[j] = beats ? i : best[j];
  }
}

// The loops above, each in a baseline and an AVX2 clone.
SURFELCORE_SIMD_CLONES float row_max_of(const float* v, std::size_t n) {
  return simd::lane_max(v, n);
}
SURFELCORE_SIMD_CLONES std::size_t first_argmax_of(const float* row, const float* shift,
                                                   std::size_t n, float* out) {
  return first_argmax(row, shift, n, out);
}
SURFELCORE_SIMD_CLONES void running_max_of(const float* row, std::size_t n, float* cmax) {
  running_max(row, n, cmax);
}
SURFELCORE_SIMD_CLONES void running_argmax_of(const float* row, float shift, std::int32_t i,
                                              std::size_t n, float* top, std::int32_t* best) {
  running_argmax(row, shift, i, n, top, best);
}
double row_max_of(const double* v, std::size_t n) { return simd::lane_max(v, n); }
std::size_t first_argmax_of(const double* row, const double* shift, std::size_t n, double* out) {
  return first_argmax(row, shift, n, out);
}
void running_max_of(const double* row, std::size_t n, double* cmax) { running_max(row, n, cmax); }
void running_argmax_of(const double* row, double shift, std::int32_t i, std::size_t n, double* top,
                       std::int32_t* best) {
  running_argmax(row, shift, i, n, top, best);
}

/// Columns are split into blocks of this many for the column passes: one thread owns a block
/// and adds its rows in order (the same sums for any thread count).
constexpr std::size_t kColumnBlock = 256;

}  // namespace

template <typename T>
void dual_softmax_maxima(const T* scores, std::size_t rows, std::size_t cols, T* row_lse,
                         T* col_lse, std::int64_t* best_col, std::int64_t* best_row,
                         int num_threads) {
  if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
  if (rows < 1 || cols < 1) throw std::invalid_argument("scores must have rows and columns");
  if (rows > static_cast<std::size_t>(std::numeric_limits<std::int32_t>::max())) {
    throw std::invalid_argument("scores have more rows than int32 indexes");
  }
  const std::size_t blocks = (cols + kColumnBlock - 1) / kColumnBlock;
  const bool parallel = num_threads > 1 && rows * cols > 4096;

  // Columns: their maxima, then their sums of exponentials, rows in order within a block.
#pragma omp parallel for num_threads(num_threads) schedule(static) if (parallel)
  for (std::size_t b = 0; b < blocks; ++b) {
    const std::size_t j0 = b * kColumnBlock, n = std::min(cols, j0 + kColumnBlock) - j0;
    T* cmax = col_lse + j0;
    std::copy(scores + j0, scores + j0 + n, cmax);
    for (std::size_t i = 1; i < rows; ++i) running_max_of(scores + i * cols + j0, n, cmax);
    std::vector<T> sum(n, T(0));
    for (std::size_t i = 0; i < rows; ++i)
      add_exp_minus(scores + i * cols + j0, cmax, n, sum.data());
    for (std::size_t j = 0; j < n; ++j) cmax[j] += std::log(sum[j]);  // now col_lse
  }

  // Rows: their normalisers, and the column each row's probability peaks at.
#pragma omp parallel num_threads(num_threads) if (parallel)
  {
    std::vector<T> buffer(cols);
#pragma omp for schedule(static)
    for (std::size_t i = 0; i < rows; ++i) {
      const T* row = scores + i * cols;
      const T m = row_max_of(row, cols);
      exp_minus(row, m, cols, buffer.data());
      row_lse[i] = m + std::log(lane_sum(buffer.data(), cols));
      best_col[i] = static_cast<std::int64_t>(first_argmax_of(row, col_lse, cols, buffer.data()));
    }
  }

  // Columns again: the row each column's probability peaks at (rows in order: the first wins).
#pragma omp parallel for num_threads(num_threads) schedule(static) if (parallel)
  for (std::size_t b = 0; b < blocks; ++b) {
    const std::size_t j0 = b * kColumnBlock, n = std::min(cols, j0 + kColumnBlock) - j0;
    std::vector<T> top(n);
    std::vector<std::int32_t> best(n, 0);
    for (std::size_t j = 0; j < n; ++j) top[j] = T(2) * scores[j0 + j] - row_lse[0];
    for (std::size_t i = 1; i < rows; ++i) {
      running_argmax_of(scores + i * cols + j0, row_lse[i], static_cast<std::int32_t>(i), n,
                        top.data(), best.data());
    }
    std::copy(best.begin(), best.end(), best_row + j0);
  }
}

template void dual_softmax_maxima<float>(const float*, std::size_t, std::size_t, float*, float*,
                                         std::int64_t*, std::int64_t*, int);
template void dual_softmax_maxima<double>(const double*, std::size_t, std::size_t, double*, double*,
                                          std::int64_t*, std::int64_t*, int);

}  // namespace surfelcore
