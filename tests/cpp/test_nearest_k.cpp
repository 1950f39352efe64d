// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The network's exact float64 neighbourhoods: the k smallest (distance, index) within the ball,
// checked against a full sort, with ties (a grid with duplicates), NaN and any thread count.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <vector>

#include "surfelcore/nearest_k.hpp"

namespace surfelcore {
namespace {

/// Points on an integer grid (many equal distances), every tenth point duplicated.
std::vector<double> grid_with_duplicates() {
  std::vector<double> pts;
  for (int x = 0; x < 6; ++x) {
    for (int y = 0; y < 5; ++y) {
      for (int z = 0; z < 4; ++z) {
        const int copies = (x + y + z) % 10 == 0 ? 2 : 1;
        for (int c = 0; c < copies; ++c) pts.insert(pts.end(), {double(x), double(y), double(z)});
      }
    }
  }
  return pts;
}

/// What nearest_k must return for one query: a stable sort by the same float64 distance.
void reference(const std::vector<double>& pts, const double* q, std::size_t k, double max_d2,
               std::vector<std::int64_t>& index, std::vector<double>& d2) {
  const std::size_t n = pts.size() / 3;
  std::vector<double> dist(n);
  for (std::size_t j = 0; j < n; ++j) {
    const double dx = pts[3 * j] - q[0], dy = pts[3 * j + 1] - q[1], dz = pts[3 * j + 2] - q[2];
    dist[j] = dx * dx + dy * dy + dz * dz;
  }
  std::vector<std::size_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](auto a, auto b) { return dist[a] < dist[b]; });
  index.assign(k, 0);
  d2.assign(k, std::numeric_limits<double>::infinity());
  std::size_t s = 0;
  for (std::size_t j : order) {
    if (s == k || !(dist[j] <= max_d2)) break;
    index[s] = static_cast<std::int64_t>(j);
    d2[s++] = dist[j];
  }
}

TEST(NearestK, MatchesAFullSortWithTiesAndBalls) {
  const std::vector<double> pts = grid_with_duplicates();
  const std::size_t n = pts.size() / 3;
  std::vector<double> queries(pts);  // the points themselves: every distance ties somewhere
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 6.0);
  for (int i = 0; i < 40; ++i) queries.insert(queries.end(), {u(rng), u(rng), u(rng)});
  const std::size_t m = queries.size() / 3;
  for (const std::size_t k : {std::size_t{1}, std::size_t{3}, std::size_t{16}, n}) {
    for (const double radius : {1.0, 1.5, std::numeric_limits<double>::infinity()}) {
      std::vector<std::int64_t> index(m * k), want_index;
      std::vector<double> d2(m * k), want_d2;
      nearest_k(pts.data(), n, queries.data(), m, k, radius * radius, index.data(), d2.data(), 1);
      for (std::size_t i = 0; i < m; ++i) {
        reference(pts, &queries[3 * i], k, radius * radius, want_index, want_d2);
        for (std::size_t s = 0; s < k; ++s) {
          ASSERT_EQ(index[i * k + s], want_index[s]) << "query " << i << " slot " << s;
          ASSERT_EQ(d2[i * k + s], want_d2[s]) << "query " << i << " slot " << s;
        }
      }
      // Any thread count gives the same answer, bit for bit.
      std::vector<std::int64_t> index2(m * k);
      std::vector<double> d2b(m * k);
      nearest_k(pts.data(), n, queries.data(), m, k, radius * radius, index2.data(), d2b.data(), 3);
      EXPECT_EQ(index, index2);
      EXPECT_EQ(d2, d2b);
    }
  }
}

TEST(NearestK, NaNNeverRanksAndBadArgumentsThrow) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<double> pts = {0, 0, 0, nan, 0, 0, 2, 0, 0};
  const std::vector<double> queries = {0.5, 0, 0, nan, nan, nan};
  std::vector<std::int64_t> index(6);
  std::vector<double> d2(6);
  nearest_k(pts.data(), 3, queries.data(), 2, 3, std::numeric_limits<double>::infinity(),
            index.data(), d2.data(), 1);
  EXPECT_EQ(index[0], 0);
  EXPECT_EQ(index[1], 2);
  EXPECT_TRUE(std::isinf(d2[2]));  // the NaN point fills no slot
  for (int s = 3; s < 6; ++s) EXPECT_TRUE(std::isinf(d2[s]) && index[s] == 0);  // NaN query
  EXPECT_THROW(nearest_k(pts.data(), 3, queries.data(), 2, 0, 1.0, index.data(), d2.data(), 1),
               std::invalid_argument);
  EXPECT_THROW(nearest_k(pts.data(), 3, queries.data(), 2, 4, 1.0, index.data(), d2.data(), 1),
               std::invalid_argument);
}

}  // namespace
}  // namespace surfelcore
