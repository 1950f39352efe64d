// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/anchor_conv.hpp"

#include <algorithm>
#include <stdexcept>
#include <vector>

#include "surfelcore/parallel.hpp"
#include "surfelcore/simd.hpp"

namespace surfelcore {

namespace {

/// Members of every (rotation, orbit) bin as offsets of (k, a) rows in a point's transposed
/// input, in (k, a) order: `start[b]..start[b + 1]` index `members`.
struct BinMembers {
  std::vector<std::size_t> start;
  std::vector<std::size_t> members;
};

BinMembers bin_members(const std::int64_t* table, std::size_t rotations, std::size_t cells,
                       std::size_t orbits) {
  BinMembers out;
  std::vector<std::size_t> count(rotations * orbits + 1, 0);
  for (std::size_t r = 0; r < rotations; ++r) {
    for (std::size_t j = 0; j < cells; ++j) {
      const std::int64_t o = table[r * cells + j];
      if (o < 0 || static_cast<std::size_t>(o) >= orbits) {
        throw std::invalid_argument("table values must lie in [0, orbits)");
      }
      ++count[r * orbits + static_cast<std::size_t>(o) + 1];
    }
  }
  for (std::size_t b = 1; b < count.size(); ++b) count[b] += count[b - 1];
  out.start = count;
  out.members.resize(rotations * cells);
  for (std::size_t r = 0; r < rotations; ++r) {
    for (std::size_t j = 0; j < cells; ++j) {  // ascending j: (k, a) order within each bin
      out.members[count[r * orbits + static_cast<std::size_t>(table[r * cells + j])]++] = j;
    }
  }
  return out;
}

// The orbit sums and the aggregation are bound by their adds and multiply-adds, and wheels are
// built for the baseline x86-64 (SSE2): on x86-64 with GCC their inner loops also get an
// AVX2 + FMA clone, picked at load time. Vectors run over channels only, so every value is
// summed in the same order by both clones: the orbit sums (adds only) give the same bits on
// every CPU; the aggregation's clone fuses each multiply-add (one rounding, not two), so its
// bits follow the clone the CPU picks, never the thread count.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define SURFELCORE_INLINE inline __attribute__((always_inline))
#else
#define SURFELCORE_INLINE inline
#endif

/// dst = the sum of the `count` rows `members` of `rows` (each `c` long), in that order; zeros for
/// none. Chunks of channels are summed in registers and stored once (adding row by row into dst
/// took twice as long).
template <typename T>
SURFELCORE_INLINE void sum_rows(const T* rows, const std::size_t* members, std::size_t count,
                                std::size_t c, T* __restrict dst) {
  constexpr std::size_t kChunk = 32 / sizeof(T) * 2;  // two AVX registers
  std::size_t ch = 0;
  for (; ch + kChunk <= c; ch += kChunk) {
    T acc[kChunk] = {};
    for (std::size_t i = 0; i < count; ++i) {
      const T* __restrict src = rows + members[i] * c + ch;
      for (std::size_t j = 0; j < kChunk; ++j) acc[j] += src[j];
    }
    for (std::size_t j = 0; j < kChunk; ++j) dst[ch + j] = acc[j];
  }
  for (; ch < c; ++ch) {
    T acc = 0;
    for (std::size_t i = 0; i < count; ++i) acc += rows[members[i] * c + ch];
    dst[ch] = acc;
  }
}

/// One point's orbit sums: its input `g` with channels last, (k, a, c) (every member of a bin is
/// then a contiguous row, so the sums run over channels in vector registers; (k, c, a) input is
/// transposed into `local` first), then every (rotation, orbit) bin of `bm` summed into `out`.
template <typename T>
SURFELCORE_INLINE void point_bins_impl(const T* __restrict g, bool channels_last,
                                       std::size_t kernel, std::size_t anchors, std::size_t c,
                                       const BinMembers& bm, std::size_t bins, T* __restrict local,
                                       T* __restrict out) {
  if (channels_last) {
    for (std::size_t b = 0; b < bins; ++b) {
      sum_rows(g, bm.members.data() + bm.start[b], bm.start[b + 1] - bm.start[b], c, out + b * c);
    }
    return;
  }
  for (std::size_t k = 0; k < kernel; ++k) {
    const T* src = g + k * c * anchors;
    T* dst = local + k * anchors * c;
    for (std::size_t ch = 0; ch < c; ++ch) {
      for (std::size_t a = 0; a < anchors; ++a) dst[a * c + ch] = src[ch * anchors + a];
    }
  }
  for (std::size_t b = 0; b < bins; ++b) {
    sum_rows(local, bm.members.data() + bm.start[b], bm.start[b + 1] - bm.start[b], c, out + b * c);
  }
}

SURFELCORE_SIMD_CLONES void point_bins(const float* g, bool channels_last, std::size_t kernel,
                                       std::size_t anchors, std::size_t c, const BinMembers& bm,
                                       std::size_t bins, float* local, float* out) {
  point_bins_impl(g, channels_last, kernel, anchors, c, bm, bins, local, out);
}
SURFELCORE_SIMD_CLONES void point_bins(const double* g, bool channels_last, std::size_t kernel,
                                       std::size_t anchors, std::size_t c, const BinMembers& bm,
                                       std::size_t bins, double* local, double* out) {
  point_bins_impl(g, channels_last, kernel, anchors, c, bm, bins, local, out);
}

/// One query's aggregation over kernel points known at compile time: each run of one vector's
/// width of the output is summed for all `K` kernel points in registers while the neighbours'
/// rows stream past once (an axpy per nonzero weight re-read and re-wrote the output from cache
/// for every neighbour). Zero weights are multiplied like the others: fma(0, x, acc) is acc for
/// finite x, so every sum is the same, in the same neighbour order, as with them skipped.
template <typename T, std::size_t K>
SURFELCORE_INLINE void aggregate_query_fixed(const T* features, std::size_t width,
                                             const std::int64_t* index, const T* w,
                                             std::size_t neighbours, T* __restrict out) {
  constexpr std::size_t kLanes = 32 / sizeof(T);  // one AVX register
  std::size_t f0 = 0;
  for (; f0 + kLanes <= width; f0 += kLanes) {
    T acc[K][kLanes] = {};
    for (std::size_t j = 0; j < neighbours; ++j) {
      const T* __restrict row = features + static_cast<std::size_t>(index[j]) * width + f0;
      T r[kLanes];
#pragma GCC unroll 8
      for (std::size_t f = 0; f < kLanes; ++f) r[f] = row[f];
#pragma GCC unroll 8
      for (std::size_t k = 0; k < K; ++k) {
        const T wk = w[k * neighbours + j];
#pragma GCC unroll 8
        for (std::size_t f = 0; f < kLanes; ++f) acc[k][f] += wk * r[f];
      }
    }
    for (std::size_t k = 0; k < K; ++k) {
      for (std::size_t f = 0; f < kLanes; ++f) out[k * width + f0 + f] = acc[k][f];
    }
  }
  for (; f0 < width; ++f0) {
    for (std::size_t k = 0; k < K; ++k) {
      T acc = 0;
      for (std::size_t j = 0; j < neighbours; ++j) {
        acc += w[k * neighbours + j] * features[static_cast<std::size_t>(index[j]) * width + f0];
      }
      out[k * width + f0] = acc;
    }
  }
}

/// out (kernel, width) of one query, kernel points in groups of at most 8 summed in registers
/// (13 accumulators and the row spilled them: the E2PN position branch's 13 run as 7 + 6, each
/// group streaming the rows again from cache); every sum in neighbour order.
template <typename T>
SURFELCORE_INLINE void aggregate_query_impl(const T* features, std::size_t width,
                                            const std::int64_t* index, const T* w,
                                            std::size_t neighbours, std::size_t kernel, T* out) {
  constexpr std::size_t kGroup = 8;
  const std::size_t groups = (kernel + kGroup - 1) / kGroup;
  std::size_t k0 = 0;
  for (std::size_t g = 0; g < groups; ++g) {
    const std::size_t size = (kernel - k0) / (groups - g);  // balanced: 13 -> 6 + 7
    const T* wg = w + k0 * neighbours;
    T* og = out + k0 * width;
    switch (size) {
#define SURFELCORE_FIXED_KERNEL(K)                                           \
  case K:                                                                    \
    aggregate_query_fixed<T, K>(features, width, index, wg, neighbours, og); \
    break;
      SURFELCORE_FIXED_KERNEL(1)
      SURFELCORE_FIXED_KERNEL(2)
      SURFELCORE_FIXED_KERNEL(3)
      SURFELCORE_FIXED_KERNEL(4)
      SURFELCORE_FIXED_KERNEL(5)
      SURFELCORE_FIXED_KERNEL(6)
      SURFELCORE_FIXED_KERNEL(7)
      SURFELCORE_FIXED_KERNEL(8)
#undef SURFELCORE_FIXED_KERNEL
      default:
        break;  // unreachable: 1 <= size <= kGroup
    }
    k0 += size;
  }
}

SURFELCORE_SIMD_CLONES void aggregate_query(const float* features, std::size_t width,
                                            const std::int64_t* index, const float* w,
                                            std::size_t neighbours, std::size_t kernel,
                                            float* out) {
  aggregate_query_impl(features, width, index, w, neighbours, kernel, out);
}
SURFELCORE_SIMD_CLONES void aggregate_query(const double* features, std::size_t width,
                                            const std::int64_t* index, const double* w,
                                            std::size_t neighbours, std::size_t kernel,
                                            double* out) {
  aggregate_query_impl(features, width, index, w, neighbours, kernel, out);
}

}  // namespace

template <typename T>
void orbit_bins(const T* grouped, std::size_t rows, std::size_t row_stride, std::size_t kernel,
                std::size_t channels, std::size_t anchors, bool channels_last,
                const std::int64_t* table, std::size_t rotations, std::size_t orbits, T* bins,
                int num_threads) {
  if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
  const std::size_t cells = kernel * anchors;
  if (row_stride < cells * channels) {
    throw std::invalid_argument("row_stride must be at least kernel * channels * anchors");
  }
  const BinMembers bm = bin_members(table, rotations, cells, orbits);
  const std::size_t c = channels;
  detail::ParallelErrors errors;
#pragma omp parallel num_threads(num_threads) if (num_threads > 1 && rows > 16)
  {
    std::vector<T> local;
    errors.run([&] { local.resize(channels_last ? 0 : cells * c); });
#pragma omp for schedule(static)
    for (std::size_t p = 0; p < rows; ++p) {
      if (errors.failed()) continue;
      point_bins(grouped + p * row_stride, channels_last, kernel, anchors, c, bm,
                 rotations * orbits, local.data(), bins + p * rotations * orbits * c);
    }
  }
  errors.rethrow();
}

template <typename T>
void aggregate_neighbours(const T* features, std::size_t num_rows, std::size_t width,
                          const std::int64_t* index, const T* weights, std::size_t queries,
                          std::size_t neighbours, std::size_t kernel, T* out, int num_threads) {
  if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
  for (std::size_t i = 0; i < queries * neighbours; ++i) {
    if (index[i] < 0 || static_cast<std::size_t>(index[i]) >= num_rows) {
      throw std::invalid_argument("index values must lie in [0, number of feature rows)");
    }
  }
#pragma omp parallel for num_threads(num_threads) \
    schedule(static) if (num_threads > 1 && queries > 16)
  for (std::size_t m = 0; m < queries; ++m) {
    aggregate_query(features, width, index + m * neighbours, weights + m * kernel * neighbours,
                    neighbours, kernel, out + m * kernel * width);
  }
}

template void aggregate_neighbours<float>(const float*, std::size_t, std::size_t,
                                          const std::int64_t*, const float*, std::size_t,
                                          std::size_t, std::size_t, float*, int);
template void aggregate_neighbours<double>(const double*, std::size_t, std::size_t,
                                           const std::int64_t*, const double*, std::size_t,
                                           std::size_t, std::size_t, double*, int);

template void orbit_bins<float>(const float*, std::size_t, std::size_t, std::size_t, std::size_t,
                                std::size_t, bool, const std::int64_t*, std::size_t, std::size_t,
                                float*, int);
template void orbit_bins<double>(const double*, std::size_t, std::size_t, std::size_t, std::size_t,
                                 std::size_t, bool, const std::int64_t*, std::size_t, std::size_t,
                                 double*, int);

}  // namespace surfelcore
