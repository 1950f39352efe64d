// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include "surfelcore/types.hpp"

namespace surfelcore {

/// @brief Farthest-point sampling of `num_samples` rows of an (m, 3) float32 cloud.
///
/// The first sample is drawn from `seed`; each next one is the point farthest from those already
/// taken (ties go to the smallest index), so the order is deterministic for a seed and any thread
/// count, and every prefix is itself a farthest-point sample. When num_samples >= m all indices
/// 0..m-1 are returned in order.
///
/// Exact, and sequential: the points sit in kd-tree buckets, and a sample only rescans the
/// buckets whose box is nearer to it than their farthest point's distance (the others cannot
/// change), which is a few buckets for late samples. `num_threads` is validated and otherwise
/// unused: one sample depends on the last, and a team would synchronise once per sample.
std::vector<std::int64_t> farthest_point_sampling(const Points3f& points, std::size_t num_samples,
                                                  std::uint64_t seed, int num_threads);

}  // namespace surfelcore
