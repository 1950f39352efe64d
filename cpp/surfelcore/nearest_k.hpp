// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include <cstddef>
#include <cstdint>

namespace surfelcore {

/// @brief Exact k nearest neighbours within a ball, float64, brute force: the network's
/// neighbourhoods.
///
/// For each of the `num_queries` rows of `queries` (row-major (m, 3)), the (at most) `k` rows of
/// `points` ((n, 3)) with squared distance <= `max_distance2` (+inf: no ball) and the smallest
/// squared distance, in order of (distance, index): ties go to the smaller index, so the answer
/// depends on the points alone, not on how they were scanned.
/// Distances are summed from coordinate differences (x, y, z in that order), not from the
/// |x|^2 + |y|^2 - 2 x.y expansion, whose rounding at near-coincident points is far larger.
///
/// Brute force on purpose: the network's clouds hold at most a few thousand points, where one
/// streaming pass per query beats building a tree, and the result has no tree to depend on.
/// A query or point with a NaN coordinate never ranks; slots left unfilled (fewer than k points
/// in the ball) hold index 0 and distance +inf. Writes `index` and `distance2`, both
/// (m, k). `num_threads` (>= 1) splits the queries; the result does not depend on it. Throws
/// std::invalid_argument for k < 1 or k > n.
void nearest_k(const double* points, std::size_t num_points, const double* queries,
               std::size_t num_queries, std::size_t k, double max_distance2, std::int64_t* index,
               double* distance2, int num_threads);

}  // namespace surfelcore
