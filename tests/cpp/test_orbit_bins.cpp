// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The anchor convolution's orbit sums: against a direct sum over the table, the same bits for
// any thread count, rows further apart than their blocks, and a table value out of range.
#include <gtest/gtest.h>

#include <cstdint>
#include <random>
#include <stdexcept>
#include <vector>

#include "surfelcore/orbit_bins.hpp"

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
  orbit_bins(g.data(), rows, stride, kKernel, kChannels, kAnchors, table.data(), kRotations,
             kOrbits, one.data(), 1);
  orbit_bins(g.data(), rows, stride, kKernel, kChannels, kAnchors, table.data(), kRotations,
             kOrbits, four.data(), 4);
  EXPECT_EQ(one, four);  // bitwise
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(one[i], expected[i], 1e-12) << i;
  for (std::size_t c = 0; c < kChannels; ++c) EXPECT_EQ(one[4 * kChannels + c], 0.0);  // empty
}

TEST(OrbitBins, RefusesATableValueOutsideTheOrbitsAndAShortRowStride) {
  auto table = test_table();
  const std::size_t block = kKernel * kChannels * kAnchors;
  const auto g = random_rows(2, block);
  std::vector<double> out(2 * kRotations * kOrbits * kChannels);
  EXPECT_THROW(orbit_bins(g.data(), 2, block - 1, kKernel, kChannels, kAnchors, table.data(),
                          kRotations, kOrbits, out.data(), 1),
               std::invalid_argument);
  table[5] = kOrbits;
  EXPECT_THROW(orbit_bins(g.data(), 2, block, kKernel, kChannels, kAnchors, table.data(),
                          kRotations, kOrbits, out.data(), 1),
               std::invalid_argument);
  table[5] = -1;
  EXPECT_THROW(orbit_bins(g.data(), 2, block, kKernel, kChannels, kAnchors, table.data(),
                          kRotations, kOrbits, out.data(), 1),
               std::invalid_argument);
}

}  // namespace
}  // namespace surfelcore
