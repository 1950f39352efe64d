// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The correspondence head's interpolation kernel against a direct weighted sum (any thread
// count, the same bits), and its refusal of an index outside the rows. Its rounding (torch's,
// no fused multiply-add) is checked bitwise against torch in tests/nn/test_nn_correspondence.py.
#include <gtest/gtest.h>

#include <cstdint>
#include <random>
#include <stdexcept>
#include <vector>

#include "surfelcore/interpolation.hpp"

namespace surfelcore {
namespace {

TEST(InterpolateRows, EqualsTheWeightedSumOfTheIndexedRowsForAnyThreadCount) {
  const std::size_t rows = 30, width = 21, queries = 40, neighbours = 3;
  std::mt19937 rng(7);
  std::normal_distribution<double> normal;
  std::uniform_int_distribution<std::int64_t> pick(0, rows - 1);
  std::vector<double> features(rows * width), w(queries * neighbours);
  for (auto& v : features) v = normal(rng);
  for (auto& v : w) v = normal(rng);
  std::vector<std::int64_t> index(queries * neighbours);
  for (auto& i : index) i = pick(rng);
  std::vector<double> expected(queries * width, 0.0);
  for (std::size_t m = 0; m < queries; ++m) {
    for (std::size_t j = 0; j < neighbours; ++j) {
      const auto row = static_cast<std::size_t>(index[m * neighbours + j]);
      for (std::size_t f = 0; f < width; ++f) {
        expected[m * width + f] += w[m * neighbours + j] * features[row * width + f];
      }
    }
  }
  std::vector<double> one(expected.size(), -1.0), four(expected.size(), -1.0);
  interpolate_rows(features.data(), rows, 1, width, index.data(), w.data(), queries, neighbours,
                   one.data(), width, width, 1);
  interpolate_rows(features.data(), rows, 1, width, index.data(), w.data(), queries, neighbours,
                   four.data(), width, width, 4);
  EXPECT_EQ(one, four);  // bitwise
  // The rows as 3 runs of 7 values, written into every other run of a wider array (row stride
  // 50): the same values in their places, the gaps untouched.
  std::vector<double> wide(queries * 50, -7.0);
  interpolate_rows(features.data(), rows, 3, 7, index.data(), w.data(), queries, neighbours,
                   wide.data() + 1, 50, 14, 2);
  for (std::size_t m = 0; m < queries; ++m) {
    for (std::size_t s = 0; s < 3; ++s) {
      for (std::size_t f = 0; f < 7; ++f) {
        EXPECT_EQ(wide[m * 50 + 1 + s * 14 + f], one[m * width + s * 7 + f]);
        EXPECT_EQ(wide[m * 50 + 1 + s * 14 + 7 + f], -7.0);
      }
    }
  }
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(one[i], expected[i], 1e-12) << i;
  index[7] = static_cast<std::int64_t>(rows);
  EXPECT_THROW(interpolate_rows(features.data(), rows, 1, width, index.data(), w.data(), queries,
                                neighbours, one.data(), width, width, 1),
               std::invalid_argument);
  index[7] = -2;
  EXPECT_THROW(interpolate_rows(features.data(), rows, 1, width, index.data(), w.data(), queries,
                                neighbours, one.data(), width, width, 1),
               std::invalid_argument);
  EXPECT_THROW(interpolate_rows(features.data(), rows, 1, width, index.data(), w.data(), queries, 0,
                                one.data(), width, width, 1),
               std::invalid_argument);
}

}  // namespace
}  // namespace surfelcore
