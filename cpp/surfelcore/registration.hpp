// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <memory>
#include <vector>

#include "surfelcore/types.hpp"

namespace surfelcore {

/// Read-only view of m surfels: row-major (m, 3) float32 positions and unit normals, and one
/// non-negative float32 weight per surfel (the confidence 1 - eps, 0 for invalid surfels).
struct SurfelsView {
  const float* positions = nullptr;
  const float* normals = nullptr;
  const float* weights = nullptr;
  std::size_t size = 0;
};

/// How a correspondence (source surfel p, normal n_p; target surfel q, normal n_q) is scored.
enum class ResidualType {
  PointToPlane,  ///< r = n_q . (T p - q)
  Symmetric,     ///< r = n . (T p - q), n = normalised (R n_p + n_q) (Rusinkiewicz 2019)
  PlaneToPlane,  ///< GICP: d^T (C_q + R C_p R^T)^-1 d with surfel covariances from the normals
};

enum class RobustKernel { None, Huber, GemanMcClure };

/// Every knob of refine(). The defaults are python/surfelcore/config.py's RefineConfig, the
/// single source (tests/test_refine.py compares them); fields with the same name mean the same,
/// in the same units. refine() validates every value.
struct RefineParams {
  ResidualType residual = ResidualType::PlaneToPlane;
  RobustKernel kernel = RobustKernel::Huber;
  double max_correspondence_distance = 1.0;  ///< nearest target farther than this: no pair (m)
  double kernel_scale = 0.1;                 ///< final robust-kernel scale (m)
  /// Annealing starts here (m), >= kernel_scale. refine_pose sets it to
  /// max_correspondence_distance, so the default is that default.
  double kernel_scale_initial = 1.0;
  double kernel_anneal = 0.5;            ///< scale_i = max(final, initial * anneal^i), (0, 1]
  double max_normal_angle_deg = 60.0;    ///< pairs whose normals differ more (either sign): dropped
  double plane_epsilon = 1e-3;           ///< PlaneToPlane: normal/tangent variance ratio, [1e-12, 1]
  double inlier_distance = 0.3;          ///< fitness and rmse use pairs within this (m)
  int max_iterations = 30;               ///< Gauss-Newton updates at most (0: evaluate only)
  double rotation_epsilon_deg = 0.01;    ///< converged when the update rotates less (degrees) ...
  double translation_epsilon = 1e-4;     ///< ... and translates less (m), at the final kernel scale
  std::size_t min_correspondences = 30;  ///< fewer weighted pairs: stop, converged = false
  int num_threads = 0;                   ///< 0: every core (resolve_num_threads)
};

struct RefineOutput {
  /// The refined pose, p_target = T p_source.
  Eigen::Matrix4d transformation = Eigen::Matrix4d::Identity();
  int iterations = 0;      ///< Gauss-Newton updates applied
  bool converged = false;  ///< the last update fell below both epsilons at the final kernel scale
  /// Share of source surfels whose nearest target surfel lies within inlier_distance.
  double fitness = 0.0;
  double rmse = 0.0;  ///< point-to-plane (target normal) rmse over those inliers (m)
  std::size_t num_inliers = 0;
  std::size_t num_correspondences = 0;  ///< weighted pairs at the returned pose
};

/// @brief Surfel-aware fine alignment: robust, weighted Gauss-Newton ICP on SE(3).
///
/// Each iteration transforms the source by the current pose, pairs every source surfel with its
/// nearest target surfel (exact: smallest float32 squared distance, ties to the smallest target
/// index; a kd-tree built once per call, each surfel's search started from its neighbour of the
/// previous iteration, which prunes more and finds the same pair) within
/// max_correspondence_distance and with
/// compatible normals, weighs the pair by w_p * w_q * kernel(r) (IRLS, kernel scale annealed
/// from kernel_scale_initial down to kernel_scale) and solves the 6x6 normal equations with
/// LDLT for a left update T <- [exp(dtheta) | dt] T. One parallel loop runs over fixed blocks of
/// 512 source surfels, each searched and summed serially in double precision; the block sums are
/// added in block order, so the result is bitwise the same for every num_threads.
///
/// Never returns NaN: when fewer than min_correspondences weighted pairs remain, or the normal
/// equations give a non-finite step, it stops, keeps the last good pose and reports
/// converged = false. fitness and rmse are evaluated at the returned pose.
/// @param[in] source, target  surfels; the target must outlive the call (it is indexed in place)
/// @param[in] initial  initial pose; its rotation block is projected onto SO(3)
/// @throws std::invalid_argument naming the offending input or parameter (empty or non-finite
///         surfels, negative weights, a non-rigid initial pose, an out-of-range parameter);
///         std::bad_alloc from building the kd-tree (before the parallel work: no exception
///         is thrown inside an OpenMP region).
RefineOutput refine(const SurfelsView& source, const SurfelsView& target,
                    const Eigen::Matrix4d& initial, const RefineParams& params);

/// refine() from several initial poses against one target: its kd-tree is built once (a
/// registration tries many starts). Results in the order of `initials`, each the same as a
/// separate call would give. Every pose is checked before any work.
std::vector<RefineOutput> refine(const SurfelsView& source, const SurfelsView& target,
                                 const std::vector<Eigen::Matrix4d>& initials,
                                 const RefineParams& params);

namespace detail {
class NearestTree;
}

/// @brief The exact nearest-neighbour tree of a target's positions, built once for every refine()
/// against that target (a registration refines against one target two to six times; the tree of
/// 20k surfels takes ~3 ms). Borrows `positions` ((size, 3) float32), which must outlive it; the
/// answers are those of the tree refine() builds itself, so results are bitwise the same.
class TargetTree {
 public:
  /// @throws std::invalid_argument for no points; std::bad_alloc.
  TargetTree(const float* positions, std::size_t size);
  ~TargetTree();
  TargetTree(const TargetTree&) = delete;
  TargetTree& operator=(const TargetTree&) = delete;

  /// Whether it was built on exactly these positions (the same array, not a copy).
  bool indexes(const float* positions, std::size_t size) const noexcept {
    return positions == positions_ && size == size_;
  }
  const detail::NearestTree& tree() const noexcept { return *tree_; }

 private:
  const float* positions_;
  std::size_t size_;
  std::unique_ptr<detail::NearestTree> tree_;
};

/// refine() from several initial poses against a prebuilt TargetTree of `target.positions`.
/// @throws std::invalid_argument as refine(), and when `tree` indexes other positions.
std::vector<RefineOutput> refine(const SurfelsView& source, const SurfelsView& target,
                                 const TargetTree& tree,
                                 const std::vector<Eigen::Matrix4d>& initials,
                                 const RefineParams& params);

}  // namespace surfelcore
