// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The E2PN anchor convolution's inference kernels (surfelcore.nn calls them without autograd on
// the CPU): the neighbour aggregation and the orbit sums before the product with the weight.
#pragma once

#include <cstddef>
#include <cstdint>

namespace surfelcore {

/// @brief Sums an anchor convolution's input into the orbits of its tied weights: the network's
/// equivariant convolution with ~4x fewer multiplications than the expanded weight needs.
///
/// An E2PN kernel branch reads, for output anchor r, the weight of orbit `table[r, k, a]` at
/// kernel point k and input anchor a (the weights are tied over the stabiliser's orbits, 36 or
/// 32 of them instead of K x 12). Summing the input over each orbit first,
///
///     bins[p, r, o, c] = sum over (k, a) with table[r, k, a] == o of grouped[p, k, c, a],
///
/// leaves a product with the unexpanded (orbits x channels, out) weight. `grouped` holds `rows`
/// row-major (kernel, channels, anchors) blocks, or (kernel, anchors, channels) ones with
/// `channels_last` (the sums then read them in place; the other layout is transposed point by
/// point first), `row_stride` elements apart (at least kernel x channels x anchors; more for a
/// slice of a wider aggregation), `table` (rotations, kernel, anchors) with values in
/// [0, orbits), `bins` (rows, rotations, orbits, channels); an orbit no (k, a) maps to is 0.
/// Each bin adds its members in (k, a) order, so the result does not depend on `num_threads`
/// (>= 1, splits the rows). Throws std::invalid_argument for a table value outside [0, orbits).
template <typename T>
void orbit_bins(const T* grouped, std::size_t rows, std::size_t row_stride, std::size_t kernel,
                std::size_t channels, std::size_t anchors, bool channels_last,
                const std::int64_t* table, std::size_t rotations, std::size_t orbits, T* bins,
                int num_threads);

extern template void orbit_bins<float>(const float*, std::size_t, std::size_t, std::size_t,
                                       std::size_t, std::size_t, bool, const std::int64_t*,
                                       std::size_t, std::size_t, float*, int);
extern template void orbit_bins<double>(const double*, std::size_t, std::size_t, std::size_t,
                                        std::size_t, std::size_t, bool, const std::int64_t*,
                                        std::size_t, std::size_t, double*, int);

/// @brief Sums neighbour features onto kernel points: the anchor convolution's aggregation with
/// the gather fused in.
///
///     out[m, k, :] = sum over j of weights[m, k, j] * features[index[m, j], :]
///
/// `features` is row-major (num_rows, width), `index` (queries, neighbours) with values in
/// [0, num_rows), `weights` (queries, kernel, neighbours), `out` (queries, kernel, width). Each
/// query's sums of up to 8 kernel points at a time stay in registers while its neighbours' rows
/// stream past once; zero weights (most: a kernel point correlates with the neighbours within
/// its sigma only, the ball mask zeroes the rest) leave a sum of finite features unchanged.
/// Neighbours are added in index order, so the result does not depend on `num_threads` (>= 1,
/// splits the queries). Throws std::invalid_argument for an index outside [0, num_rows).
template <typename T>
void aggregate_neighbours(const T* features, std::size_t num_rows, std::size_t width,
                          const std::int64_t* index, const T* weights, std::size_t queries,
                          std::size_t neighbours, std::size_t kernel, T* out, int num_threads);

extern template void aggregate_neighbours<float>(const float*, std::size_t, std::size_t,
                                                 const std::int64_t*, const float*, std::size_t,
                                                 std::size_t, std::size_t, float*, int);
extern template void aggregate_neighbours<double>(const double*, std::size_t, std::size_t,
                                                  const std::int64_t*, const double*, std::size_t,
                                                  std::size_t, std::size_t, double*, int);

}  // namespace surfelcore
