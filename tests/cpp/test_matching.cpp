// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The dual-softmax statistics against the softmaxes written out in double (float input: the
// polynomial exponential's error), the same values for any thread count, the first index on
// ties, and NaN reaching the normalisers. Agreement with torch's matching is checked in
// tests/nn/test_nn_matching.py.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include "surfelcore/matching.hpp"

namespace surfelcore {
namespace {

struct Stats {
  std::vector<float> row_lse, col_lse;
  std::vector<std::int64_t> best_col, best_row;
};

Stats run(const std::vector<float>& s, std::size_t rows, std::size_t cols, int threads) {
  Stats out{std::vector<float>(rows), std::vector<float>(cols), std::vector<std::int64_t>(rows),
            std::vector<std::int64_t>(cols)};
  dual_softmax_maxima(s.data(), rows, cols, out.row_lse.data(), out.col_lse.data(),
                      out.best_col.data(), out.best_row.data(), threads);
  return out;
}

TEST(DualSoftmaxMaxima, EqualsTheSoftmaxesWrittenOutForAnyThreadCount) {
  // 300 columns: one full block of 256 and a partial one; scores as wide as the head's
  // (unit descriptors times a scale of ~20).
  const std::size_t rows = 70, cols = 300;
  std::mt19937 rng(3);
  std::normal_distribution<float> normal(0.0f, 8.0f);
  std::vector<float> s(rows * cols);
  for (auto& v : s) v = normal(rng);
  const Stats one = run(s, rows, cols, 1);
  for (std::size_t i = 0; i < rows; ++i) {
    double sum = 0;
    for (std::size_t j = 0; j < cols; ++j) sum += std::exp(double(s[i * cols + j]));
    EXPECT_NEAR(one.row_lse[i], std::log(sum), 2e-5 * std::abs(std::log(sum)) + 2e-6);
  }
  std::vector<double> col(cols, 0.0);
  for (std::size_t i = 0; i < rows; ++i) {
    for (std::size_t j = 0; j < cols; ++j) col[j] += std::exp(double(s[i * cols + j]));
  }
  for (std::size_t j = 0; j < cols; ++j) {
    EXPECT_NEAR(one.col_lse[j], std::log(col[j]), 2e-5 * std::abs(std::log(col[j])) + 2e-6);
  }
  // The argmaxes of P itself, from the double normalisers (random scores: no near ties).
  for (std::size_t i = 0; i < rows; ++i) {
    std::size_t best = 0;
    for (std::size_t j = 1; j < cols; ++j) {
      if (2.0 * s[i * cols + j] - std::log(col[j]) > 2.0 * s[i * cols + best] - std::log(col[best]))
        best = j;
    }
    EXPECT_EQ(one.best_col[i], static_cast<std::int64_t>(best));
  }
  for (std::size_t j = 0; j < cols; ++j) {
    std::size_t best = 0;
    for (std::size_t i = 1; i < rows; ++i) {
      if (2.0 * s[i * cols + j] - one.row_lse[i] > 2.0 * s[best * cols + j] - one.row_lse[best])
        best = i;
    }
    EXPECT_EQ(one.best_row[j], static_cast<std::int64_t>(best));
  }
  for (int threads : {2, 3, 8}) {
    const Stats many = run(s, rows, cols, threads);
    EXPECT_EQ(many.row_lse, one.row_lse);  // bitwise
    EXPECT_EQ(many.col_lse, one.col_lse);
    EXPECT_EQ(many.best_col, one.best_col);
    EXPECT_EQ(many.best_row, one.best_row);
  }
}

TEST(DualSoftmaxMaxima, TiesGoToTheFirstIndexAndOneRowOrColumnWorks) {
  const Stats equal = run(std::vector<float>(12, 1.5f), 3, 4, 2);
  for (float v : equal.row_lse) EXPECT_NEAR(v, 1.5f + std::log(4.0f), 1e-6);
  for (float v : equal.col_lse) EXPECT_NEAR(v, 1.5f + std::log(3.0f), 1e-6);
  for (auto j : equal.best_col) EXPECT_EQ(j, 0);
  for (auto i : equal.best_row) EXPECT_EQ(i, 0);
  const Stats single = run({-3.0f}, 1, 1, 1);
  EXPECT_NEAR(single.row_lse[0], -3.0f, 1e-6);
  EXPECT_NEAR(single.col_lse[0], -3.0f, 1e-6);
  // Scores 200 apart: the small one's exponential underflows and adds nothing, finitely.
  const Stats wide = run({0.0f, -200.0f}, 1, 2, 1);
  EXPECT_NEAR(wide.row_lse[0], 0.0f, 1e-6);
  EXPECT_EQ(wide.best_col[0], 0);
}

TEST(DualSoftmaxMaxima, NaNAndInfiniteScoresReachTheNormalisers) {
  std::vector<float> s(20, 0.5f);
  s[7] = std::numeric_limits<float>::quiet_NaN();  // row 1, column 2 of (4, 5)
  const Stats out = run(s, 4, 5, 2);
  EXPECT_TRUE(std::isnan(out.row_lse[1]));
  EXPECT_TRUE(std::isnan(out.col_lse[2]));
  EXPECT_FALSE(std::isnan(out.row_lse[0]));
  s[7] = std::numeric_limits<float>::infinity();
  EXPECT_FALSE(std::isfinite(run(s, 4, 5, 1).row_lse[1]));
  EXPECT_THROW(run(s, 4, 5, 0), std::invalid_argument);
}

}  // namespace
}  // namespace surfelcore
