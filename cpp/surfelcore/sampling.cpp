// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/sampling.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numeric>
#include <stdexcept>

#include "surfelcore/simd.hpp"

namespace surfelcore {

namespace {
std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

/// One bucket's update after a sample at `c` (its points in structure-of-arrays order, `n` of
/// them): each distance to the sample set drops to the distance to `c` where that is nearer;
/// returns the bucket's largest distance. Branch-free loops that vectorise, in a baseline and an
/// AVX2 clone; this file is compiled without fused multiply-adds, so both round alike.
SURFELCORE_SIMD_CLONES float update_bucket(const float* __restrict x, const float* __restrict y,
                                           const float* __restrict z, std::size_t n, const float* c,
                                           float* __restrict min_d2) {
  const float cx = c[0], cy = c[1], cz = c[2];
  for (std::size_t i = 0; i < n; ++i) {
    const float dx = x[i] - cx, dy = y[i] - cy, dz = z[i] - cz;
    const float d2 = dx * dx + dy * dy + dz * dz;
    min_d2[i] = d2 < min_d2[i] ? d2 : min_d2[i];
  }
  return simd::lane_max(min_d2, n);
}

/// A leaf of points, contiguous in the bucket order, with its bounding box and the largest
/// distance-to-the-sample of its points (ties: the smallest original index).
struct Bucket {
  std::array<float, 3> lo, hi;
  std::size_t begin, end;
  float max_d2;
  std::int64_t arg;
};

/// Lower bound of the float distance from `c` to any point of the box: float subtraction,
/// squaring and addition of non-negative terms are monotone, so it never exceeds
/// squared_distance(p, c) for a point p inside.
inline float box_distance(const Bucket& b, const float* c) {
  float d2 = 0.0f;
  for (int a = 0; a < 3; ++a) {
    const float below = b.lo[a] - c[a], above = c[a] - b.hi[a];
    const float d = below > 0.0f ? below : (above > 0.0f ? above : 0.0f);
    d2 += d * d;
  }
  return d2;
}

/// Median splits along the widest axis down to `leaf` points: balanced buckets with tight boxes
/// whatever the density (LiDAR scans are dense near the sensor, sparse far away).
std::vector<Bucket> build_buckets(const float* pts, std::vector<std::int64_t>& order,
                                  std::size_t leaf) {
  std::vector<Bucket> buckets;
  std::vector<std::pair<std::size_t, std::size_t>> todo{{0, order.size()}};
  while (!todo.empty()) {
    const auto [begin, end] = todo.back();
    todo.pop_back();
    Bucket b{};
    b.lo.fill(std::numeric_limits<float>::infinity());
    b.hi.fill(-std::numeric_limits<float>::infinity());
    for (std::size_t i = begin; i < end; ++i) {
      const float* p = pts + 3 * order[i];
      for (int a = 0; a < 3; ++a) {
        b.lo[a] = std::min(b.lo[a], p[a]);
        b.hi[a] = std::max(b.hi[a], p[a]);
      }
    }
    if (end - begin <= leaf) {
      b.begin = begin;
      b.end = end;
      // Infinite: the first sample rescans every bucket, which sets max_d2 and arg.
      b.max_d2 = std::numeric_limits<float>::infinity();
      b.arg = -1;
      buckets.push_back(b);
      continue;
    }
    int axis = 0;
    for (int a = 1; a < 3; ++a) {
      if (b.hi[a] - b.lo[a] > b.hi[axis] - b.lo[axis]) axis = a;
    }
    const std::size_t mid = begin + (end - begin) / 2;
    std::nth_element(order.begin() + static_cast<std::ptrdiff_t>(begin),
                     order.begin() + static_cast<std::ptrdiff_t>(mid),
                     order.begin() + static_cast<std::ptrdiff_t>(end),
                     [&](std::int64_t i, std::int64_t j) {
                       const float pi = pts[3 * i + axis], pj = pts[3 * j + axis];
                       return pi < pj || (pi == pj && i < j);  // a total order: deterministic
                     });
    todo.emplace_back(mid, end);
    todo.emplace_back(begin, mid);
  }
  return buckets;
}
}  // namespace

std::vector<std::int64_t> farthest_point_sampling(const Points3f& points, std::size_t num_samples,
                                                  std::uint64_t seed, int num_threads) {
  resolve_num_threads(num_threads);  // validated like every stage; the sampler is sequential
  // The bucket bounds and the median splits need an order on every coordinate (NaN has none).
  if (!std::all_of(points.begin(), points.end(), [](float v) { return std::isfinite(v); })) {
    throw std::invalid_argument("farthest_point_sampling: points must be finite");
  }
  const std::size_t m = points.size() / 3;
  std::vector<std::int64_t> picked;
  if (num_samples >= m) {
    picked.resize(m);
    std::iota(picked.begin(), picked.end(), std::int64_t{0});
    return picked;
  }
  picked.resize(num_samples);
  if (num_samples == 0) return picked;
  picked[0] = static_cast<std::int64_t>(splitmix64(seed) % m);

  // Exact farthest-point sampling that skips what cannot change: after a sample at c, a point's
  // distance to the sample set drops only if it is nearer to c than that distance, so a bucket
  // whose box lies farther from c than its largest distance is left alone. Late samples touch a
  // few buckets instead of all m points. Same picks as the brute-force scan, ties included.
  std::vector<std::int64_t> order(m);
  std::iota(order.begin(), order.end(), std::int64_t{0});
  // Every sample walks the list of buckets, so many small ones cost more than the few extra points
  // a large one scans: 512 took 1,024 samples of 13-29k surfels 5.6-10.2 -> 3.0-5.1 ms against
  // 32 (and 16,384 of 120k raw points 274 -> 58 ms); the picks do not depend on it.
  const std::size_t leaf = std::max<std::size_t>(512, m / 2048);
  std::vector<Bucket> buckets = build_buckets(points.data(), order, leaf);
  // The points in bucket order, one array per axis, for contiguous vector scans.
  std::vector<float> x(m), y(m), z(m);
  for (std::size_t i = 0; i < m; ++i) {
    const float* p = points.data() + 3 * order[i];
    x[i] = p[0], y[i] = p[1], z[i] = p[2];
  }
  std::vector<float> min_d2(m, std::numeric_limits<float>::infinity());
  for (std::size_t s = 1; s < num_samples; ++s) {
    const float* last = points.data() + 3 * picked[s - 1];
    float best_d = -1.0f;
    std::int64_t best_i = -1;
    for (Bucket& b : buckets) {
      // No point of the box can get closer than its current largest distance: nothing changes.
      if (box_distance(b, last) < b.max_d2) {
        const std::size_t n = b.end - b.begin;
        const float bd = update_bucket(x.data() + b.begin, y.data() + b.begin, z.data() + b.begin,
                                       n, last, min_d2.data() + b.begin);
        // The farthest point of the bucket, ties to the smallest original index.
        std::int64_t bi = -1;
        for (std::size_t i = b.begin; i < b.end; ++i) {
          if (min_d2[i] == bd && (bi < 0 || order[i] < bi)) bi = order[i];
        }
        b.max_d2 = bd;
        b.arg = bi;
      }
      if (b.max_d2 > best_d || (b.max_d2 == best_d && b.arg < best_i)) {
        best_d = b.max_d2;
        best_i = b.arg;
      }
    }
    if (best_d == 0.0f) {
      // Every point coincides with a sample by now (fewer distinct points than num_samples):
      // the argmax would pick a sample again. The rest are the points not yet picked, in index
      // order, so that the indices stay distinct; clouds of distinct points never get here.
      std::vector<char> taken(m, 0);
      for (std::size_t j = 0; j < s; ++j) taken[static_cast<std::size_t>(picked[j])] = 1;
      std::size_t next = 0;
      for (std::size_t j = s; j < num_samples; ++j) {
        while (taken[next]) ++next;
        picked[j] = static_cast<std::int64_t>(next++);
      }
      break;
    }
    picked[s] = best_i;
  }
  return picked;
}

}  // namespace surfelcore
