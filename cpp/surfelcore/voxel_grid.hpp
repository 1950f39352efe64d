// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include <limits>

#include "surfelcore/types.hpp"

namespace surfelcore {

/// One surfel candidate per occupied voxel.
struct VoxelCloud {
  /// Voxel centroids relative to `origin`, (m, 3) row-major float32. Working relative to an
  /// origin near the data keeps float32 precise for coordinates far from zero (e.g. 1e7 m).
  Points3f local;
  /// Centroids in input coordinates, (m, 3) row-major, float64 (exact mean of the members).
  std::vector<double> centroids;
  /// Mean intensity of the members (empty when no intensity was given).
  std::vector<float> intensity;
  /// Number of input points in each voxel.
  std::vector<std::uint32_t> counts;
  /// Origin subtracted from `local`.
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  /// Input rows skipped: non-finite coordinates or intensity, and (0, 0, 0) placeholders.
  std::size_t num_skipped = 0;
  /// Largest finite intensity of any input row, skipped rows included (-inf when none): the
  /// input of the gamma rule, found in the same pass so that it costs no extra read.
  double max_intensity = -std::numeric_limits<double>::infinity();

  std::size_t size() const { return counts.size(); }
};

/// @brief Voxel-grid downsampling on the absolute grid floor(p / voxel_size).
///
/// Rows with a NaN/Inf coordinate or intensity, and exact (0, 0, 0) no-return placeholders, are
/// skipped. Voxels come out sorted by voxel key ((z, y, x) cell index). Each centroid is the
/// mean of its members, summed in double in a fixed order: input order within blocks of 8192
/// rows (one small hash table per block), block sums in block order; so the result is identical
/// for any thread count. One pass over the input, then a radix sort of the blocks' voxels.
/// @throws std::invalid_argument if voxel_size is not positive and finite; if a finite row's cell
///         floor(p / voxel_size) would overflow int64 (the message blames the coordinates when
///         they exceed 1e15 m, else voxel_size); if no valid point is left (the message names
///         intensity when it alone emptied the cloud); if the grid would need more than 2^21
///         voxels along an axis; or if a finite intensity exceeds float32's range (any row).
template <typename T>
VoxelCloud voxel_downsample(const PointsView<T>& points, const ValuesView<T>& intensity,
                            double voxel_size, int num_threads);

}  // namespace surfelcore
