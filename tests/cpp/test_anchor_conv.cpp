// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The anchor convolution's kernels: the orbit sums against a direct sum over the table (the same
// bits for any thread count, rows further apart than their blocks, a table value out of range)
// and the neighbour aggregation against a direct sum (zero weights, threads, a bad index).
#include <gtest/gtest.h>

#include <cstdint>
#include <random>
#include <stdexcept>
#include <vector>

#include "surfelcore/anchor_conv.hpp"

namespace surfelcore {
namespace {

constexpr std::size_t kKernel = 3, kChannels = 11, kAnchors = 4, kRotations = 2, kOrbits = 5;

std::vector<std::int64_t> test_table() {
  std::vector<std::int64_t> table(kRotations * kKernel * kAnchors);
  // Orbit 4 of rotation 0 gets no member (its bins must be zero); rotation 1 uses every orbit.
  for (std::size_t i = 0; i < table.size(); ++i) {
    table[i] = i < kKernel * kAnchors ? static_cast<std::int64_t>(i % 4)
                                      : static_cast<std::int64_t>((i * 7) % kOrbits);
  }
  return table;
}

std::vector<double> random_rows(std::size_t rows, std::size_t stride) {
  std::mt19937 rng(3);
  std::normal_distribution<double> normal;
  std::vector<double> g(rows * stride);
  for (auto& v : g) v = normal(rng);
  return g;
}

TEST(OrbitBins, EqualsTheSumOverEachOrbitForAnyThreadCountAndRowStride) {
  const std::size_t rows = 37, block = kKernel * kChannels * kAnchors, stride = block + 5;
  const auto table = test_table();
  const auto g = random_rows(rows, stride);
  std::vector<double> expected(rows * kRotations * kOrbits * kChannels, 0.0);
  for (std::size_t p = 0; p < rows; ++p) {
    for (std::size_t r = 0; r < kRotations; ++r) {
      for (std::size_t k = 0; k < kKernel; ++k) {
        for (std::size_t a = 0; a < kAnchors; ++a) {
          const auto o = static_cast<std::size_t>(table[(r * kKernel + k) * kAnchors + a]);
          for (std::size_t c = 0; c < kChannels; ++c) {
            expected[((p * kRotations + r) * kOrbits + o) * kChannels + c] +=
                g[p * stride + (k * kChannels + c) * kAnchors + a];
          }
        }
      }
    }
  }
  std::vector<double> one(expected.size(), -1.0), four(expected.size(), -1.0);
  orbit_bins(g.data(), rows, stride, kKernel, kChannels, kAnchors, false, table.data(), kRotations,
             kOrbits, one.data(), 1);
  orbit_bins(g.data(), rows, stride, kKernel, kChannels, kAnchors, false, table.data(), kRotations,
             kOrbits, four.data(), 4);
  EXPECT_EQ(one, four);  // bitwise
  // The same input with channels last, (k, a, c): the same sums in the same order.
  std::vector<double> last(g.size(), 0.0), from_last(expected.size(), -1.0);
  for (std::size_t p = 0; p < rows; ++p) {
    for (std::size_t k = 0; k < kKernel; ++k) {
      for (std::size_t c = 0; c < kChannels; ++c) {
        for (std::size_t a = 0; a < kAnchors; ++a) {
          last[p * stride + (k * kAnchors + a) * kChannels + c] =
              g[p * stride + (k * kChannels + c) * kAnchors + a];
        }
      }
    }
  }
  orbit_bins(last.data(), rows, stride, kKernel, kChannels, kAnchors, true, table.data(),
             kRotations, kOrbits, from_last.data(), 3);
  EXPECT_EQ(from_last, one);  // bitwise
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(one[i], expected[i], 1e-12) << i;
  for (std::size_t c = 0; c < kChannels; ++c) EXPECT_EQ(one[4 * kChannels + c], 0.0);  // empty
}

TEST(OrbitBins, RefusesATableValueOutsideTheOrbitsAndAShortRowStride) {
  auto table = test_table();
  const std::size_t block = kKernel * kChannels * kAnchors;
  const auto g = random_rows(2, block);
  std::vector<double> out(2 * kRotations * kOrbits * kChannels);
  EXPECT_THROW(orbit_bins(g.data(), 2, block - 1, kKernel, kChannels, kAnchors, false, table.data(),
                          kRotations, kOrbits, out.data(), 1),
               std::invalid_argument);
  table[5] = kOrbits;
  EXPECT_THROW(orbit_bins(g.data(), 2, block, kKernel, kChannels, kAnchors, false, table.data(),
                          kRotations, kOrbits, out.data(), 1),
               std::invalid_argument);
  table[5] = -1;
  EXPECT_THROW(orbit_bins(g.data(), 2, block, kKernel, kChannels, kAnchors, false, table.data(),
                          kRotations, kOrbits, out.data(), 1),
               std::invalid_argument);
}

TEST(AggregateNeighbours, EqualsTheWeightedSumOfTheIndexedRowsForAnyThreadCount) {
  const std::size_t rows = 40, width = 19, queries = 23, neighbours = 7, kernel = 5;
  const auto features = random_rows(rows, width);
  std::mt19937 rng(5);
  std::uniform_int_distribution<std::int64_t> pick(0, rows - 1);
  std::uniform_real_distribution<double> weight(-1.0, 1.0);
  std::vector<std::int64_t> index(queries * neighbours);
  for (auto& i : index) i = pick(rng);
  std::vector<double> w(queries * kernel * neighbours);
  for (std::size_t i = 0; i < w.size(); ++i) w[i] = i % 3 == 0 ? 0.0 : weight(rng);  // zeros
  std::vector<double> expected(queries * kernel * width, 0.0);
  for (std::size_t m = 0; m < queries; ++m) {
    for (std::size_t k = 0; k < kernel; ++k) {
      for (std::size_t j = 0; j < neighbours; ++j) {
        const auto row = static_cast<std::size_t>(index[m * neighbours + j]);
        for (std::size_t f = 0; f < width; ++f) {
          expected[(m * kernel + k) * width + f] +=
              w[(m * kernel + k) * neighbours + j] * features[row * width + f];
        }
      }
    }
  }
  std::vector<double> one(expected.size(), -1.0), three(expected.size(), -1.0);
  aggregate_neighbours(features.data(), rows, width, index.data(), w.data(), queries, neighbours,
                       kernel, one.data(), 1);
  aggregate_neighbours(features.data(), rows, width, index.data(), w.data(), queries, neighbours,
                       kernel, three.data(), 3);
  EXPECT_EQ(one, three);  // bitwise
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(one[i], expected[i], 1e-12) << i;
  index[4] = static_cast<std::int64_t>(rows);
  EXPECT_THROW(aggregate_neighbours(features.data(), rows, width, index.data(), w.data(), queries,
                                    neighbours, kernel, one.data(), 1),
               std::invalid_argument);
  index[4] = -1;
  EXPECT_THROW(aggregate_neighbours(features.data(), rows, width, index.data(), w.data(), queries,
                                    neighbours, kernel, one.data(), 1),
               std::invalid_argument);
}

}  // namespace
}  // namespace surfelcore
