// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include <memory>

#include "surfelcore/types.hpp"

namespace surfelcore {

/// Exact k-nearest-neighbour index over an (m, 3) float32 cloud for arbitrary queries (FLANN
/// single kd-tree). estimate_normals does not use it: its queries are the points themselves,
/// which a leaf-by-leaf search exploits (normals.cpp).
class KnnIndex {
 public:
  /// The cloud is referenced, not copied: it must outlive the index.
  KnnIndex(const float* points, std::size_t size);
  ~KnnIndex();  // defined where Impl is complete
  KnnIndex(const KnnIndex&) = delete;
  KnnIndex& operator=(const KnnIndex&) = delete;

  std::size_t size() const { return size_; }

  /// k nearest neighbours of each query (row-major (q, 3)), nearest first, the query point itself
  /// included when it is in the cloud. Writes q*k indices and squared distances.
  void search(const float* queries, std::size_t num_queries, int k, std::int64_t* indices,
              float* sq_dists, int num_threads) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::size_t size_;
};

struct NormalsResult {
  Points3f normals;                    ///< (m, 3) unit normals facing the sensor
  std::vector<std::uint8_t> valid;     ///< 1 where the neighbourhood defines a plane
  std::vector<float> mean_spacing;     ///< mean distance to the k - 1 other neighbours
  double seconds_index = 0.0;
  double seconds_knn_pca = 0.0;
};

/// @brief PCA normals over the k nearest neighbours (the point itself included).
///
/// The normal is the eigenvector of the smallest eigenvalue of the neighbourhood covariance,
/// flipped to face `sensor` (given in the same frame as `points`). A neighbourhood is invalid when
/// it has fewer than 3 points or is (numerically) collinear or a single repeated point:
/// lambda_mid <= 1e-6 * lambda_max. Invalid surfels get the fallback normal "unit vector toward the
/// sensor" ((0, 0, 1) at the sensor itself) and valid = 0; no output is ever NaN. Points exactly
/// on a line are invalid whatever their position: the eigen solver bounds lambda0 by c1 / lambda2,
/// so the rounding noise of a rank-one covariance cannot pass for a plane.
/// k is clamped to the number of points.
///
/// The neighbours are exact: the k smallest float32 squared distances, ties broken by point
/// index (the order of a stable brute-force sort), found on Morton-ordered octree leaves of at
/// most 64 points and fused with the PCA (see normals.cpp). The result is bitwise the same for
/// every thread count. seconds_index is the Morton sort and leaf tree, seconds_knn_pca the rest.
/// @throws std::invalid_argument if k < 1, points is empty or holds a non-finite coordinate or
///         one beyond 1e17 m (float32 squared distances would overflow).
NormalsResult estimate_normals(const Points3f& points, int k, const Eigen::Vector3d& sensor,
                               int num_threads);

}  // namespace surfelcore
