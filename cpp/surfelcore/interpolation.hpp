// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The correspondence head's feature interpolation at inference (surfelcore.nn calls it without
// autograd on the CPU): coarse features carried to finer points by fixed weights.
#pragma once

#include <cstddef>
#include <cstdint>

namespace surfelcore {

/// @brief Weighted sums of indexed rows, rounded as torch's ``(w * features[index]).sum(1)``:
///
///     out[m, :] = (w[m, 0] * f[index[m, 0]] + w[m, 1] * f[index[m, 1]]) + ...
///
/// every product rounded before its add (this file is compiled without fused multiply-adds), so
/// the result is bitwise that of the torch form it replaces; no (queries, neighbours, width)
/// intermediate is built. `features` is row-major (num_rows, width), `index` (queries,
/// neighbours) with values in [0, num_rows), `weights` (queries, neighbours), `out` (queries,
/// width). `neighbours` >= 1. The result does not depend on `num_threads` (>= 1, splits the
/// queries). Throws std::invalid_argument for an index outside [0, num_rows).
template <typename T>
void interpolate_rows(const T* features, std::size_t num_rows, std::size_t width,
                      const std::int64_t* index, const T* weights, std::size_t queries,
                      std::size_t neighbours, T* out, int num_threads);

extern template void interpolate_rows<float>(const float*, std::size_t, std::size_t,
                                             const std::int64_t*, const float*, std::size_t,
                                             std::size_t, float*, int);
extern template void interpolate_rows<double>(const double*, std::size_t, std::size_t,
                                              const std::int64_t*, const double*, std::size_t,
                                              std::size_t, double*, int);

}  // namespace surfelcore
