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
/// intermediate is built. `features` is row-major (num_rows, segments x length), `index`
/// (queries, neighbours) with values in [0, num_rows), `weights` (queries, neighbours). Query m's
/// row is written as `segments` runs of `length` values, run s at
/// `out + m * row_stride + s * segment_stride` (a slice of a wider array: the correspondence head
/// writes each level's channels into their place among all levels'). `neighbours` >= 1. The
/// result does not depend on `num_threads` (>= 1, splits the queries). Throws
/// std::invalid_argument for an index outside [0, num_rows).
template <typename T>
void interpolate_rows(const T* features, std::size_t num_rows, std::size_t segments,
                      std::size_t length, const std::int64_t* index, const T* weights,
                      std::size_t queries, std::size_t neighbours, T* out, std::size_t row_stride,
                      std::size_t segment_stride, int num_threads);

extern template void interpolate_rows<float>(const float*, std::size_t, std::size_t, std::size_t,
                                             const std::int64_t*, const float*, std::size_t,
                                             std::size_t, float*, std::size_t, std::size_t, int);
extern template void interpolate_rows<double>(const double*, std::size_t, std::size_t, std::size_t,
                                              const std::int64_t*, const double*, std::size_t,
                                              std::size_t, double*, std::size_t, std::size_t, int);

}  // namespace surfelcore
