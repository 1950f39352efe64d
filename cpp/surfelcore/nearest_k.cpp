// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/nearest_k.hpp"

#include <omp.h>

#include <limits>
#include <stdexcept>
#include <vector>

#include "surfelcore/parallel.hpp"

namespace surfelcore {

namespace {

/// One query: the distances to every point in a buffer (one tight loop, no branches), then
/// one pass that keeps the k best in an ascending list. A point enters only when within the ball
/// and strictly nearer than the current k-th, and shifts past entries strictly farther than
/// itself, so equal distances stay in index order. With a ball radius few points qualify, and
/// for small k the list is short: both cases the network has are cheap.
void query_one(const double* points, std::size_t n, const double* q, std::size_t k, double max_d2,
               double* buffer, std::int64_t* index, double* best) {
  const double qx = q[0], qy = q[1], qz = q[2];
  for (std::size_t j = 0; j < n; ++j) {
    const double dx = points[3 * j] - qx;
    const double dy = points[3 * j + 1] - qy;
    const double dz = points[3 * j + 2] - qz;
    buffer[j] = dx * dx + dy * dy + dz * dz;
  }
  const double inf = std::numeric_limits<double>::infinity();
  for (std::size_t s = 0; s < k; ++s) {
    best[s] = inf;
    index[s] = 0;
  }
  std::size_t count = 0;
  for (std::size_t j = 0; j < n; ++j) {
    const double d = buffer[j];
    if (!(d <= max_d2) || (count == k && !(d < best[k - 1]))) continue;  // also skips NaN
    std::size_t p = count < k ? count++ : k - 1;
    while (p > 0 && best[p - 1] > d) {
      best[p] = best[p - 1];
      index[p] = index[p - 1];
      --p;
    }
    best[p] = d;
    index[p] = static_cast<std::int64_t>(j);
  }
}

}  // namespace

void nearest_k(const double* points, std::size_t num_points, const double* queries,
               std::size_t num_queries, std::size_t k, double max_distance2, std::int64_t* index,
               double* distance2, int num_threads) {
  if (k < 1 || k > num_points) {
    throw std::invalid_argument("k must be in [1, number of points]");
  }
  if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
  detail::ParallelErrors errors;
#pragma omp parallel num_threads(num_threads) if (num_threads > 1 && num_queries > 64)
  {
    std::vector<double> buffer;
    errors.run([&] { buffer.resize(num_points); });
#pragma omp for schedule(static)
    for (std::size_t i = 0; i < num_queries; ++i) {
      if (errors.failed()) continue;
      query_one(points, num_points, queries + 3 * i, k, max_distance2, buffer.data(), index + k * i,
                distance2 + k * i);
    }
  }
  errors.rethrow();
}

}  // namespace surfelcore
