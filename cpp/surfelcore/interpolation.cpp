// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Compiled with -ffp-contract=off (CMakeLists.txt): a fused multiply-add would round once where
// torch rounds the product and the sum, and the network's inference must keep torch's bits.
#include "surfelcore/interpolation.hpp"

#include <stdexcept>

#include "surfelcore/simd.hpp"

namespace surfelcore {

namespace {

// The loops' AVX2 clones (simd.hpp) vectorise over the row only, and without contraction both
// clones round alike.

/// dst = w * src, then dst += w_j * src_j for the rest: `length` values of one query's row,
/// from rows `stride` apart.
template <typename T>
inline void weighted_row(const T* features, std::size_t stride, std::size_t length,
                         const std::int64_t* index, const T* weights, std::size_t neighbours,
                         T* __restrict dst) {
  const T* __restrict first = features + static_cast<std::size_t>(index[0]) * stride;
  for (std::size_t f = 0; f < length; ++f) dst[f] = weights[0] * first[f];
  for (std::size_t j = 1; j < neighbours; ++j) {
    const T* __restrict row = features + static_cast<std::size_t>(index[j]) * stride;
    const T w = weights[j];
    for (std::size_t f = 0; f < length; ++f) dst[f] += w * row[f];
  }
}

SURFELCORE_SIMD_CLONES void weighted_rows(const float* features, std::size_t stride,
                                          std::size_t length, const std::int64_t* index,
                                          const float* weights, std::size_t neighbours,
                                          float* dst) {
  weighted_row(features, stride, length, index, weights, neighbours, dst);
}
SURFELCORE_SIMD_CLONES void weighted_rows(const double* features, std::size_t stride,
                                          std::size_t length, const std::int64_t* index,
                                          const double* weights, std::size_t neighbours,
                                          double* dst) {
  weighted_row(features, stride, length, index, weights, neighbours, dst);
}

}  // namespace

template <typename T>
void interpolate_rows(const T* features, std::size_t num_rows, std::size_t segments,
                      std::size_t length, const std::int64_t* index, const T* weights,
                      std::size_t queries, std::size_t neighbours, T* out, std::size_t row_stride,
                      std::size_t segment_stride, int num_threads) {
  if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
  if (neighbours < 1) throw std::invalid_argument("neighbours must be at least 1");
  for (std::size_t i = 0; i < queries * neighbours; ++i) {
    if (index[i] < 0 || static_cast<std::size_t>(index[i]) >= num_rows) {
      throw std::invalid_argument("index values must lie in [0, number of feature rows)");
    }
  }
  const std::size_t width = segments * length;
#pragma omp parallel for num_threads(num_threads) \
    schedule(static) if (num_threads > 1 && queries > 16)
  for (std::size_t m = 0; m < queries; ++m) {
    for (std::size_t s = 0; s < segments; ++s) {
      weighted_rows(features + s * length, width, length, index + m * neighbours,
                    weights + m * neighbours, neighbours,
                    out + m * row_stride + s * segment_stride);
    }
  }
}

template void interpolate_rows<float>(const float*, std::size_t, std::size_t, std::size_t,
                                      const std::int64_t*, const float*, std::size_t, std::size_t,
                                      float*, std::size_t, std::size_t, int);
template void interpolate_rows<double>(const double*, std::size_t, std::size_t, std::size_t,
                                       const std::int64_t*, const double*, std::size_t, std::size_t,
                                       double*, std::size_t, std::size_t, int);

}  // namespace surfelcore
