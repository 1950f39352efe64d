// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/registration.hpp"

#include <omp.h>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "surfelcore/nearest_tree.hpp"

namespace surfelcore {

namespace {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;

/// Source surfels per reduction block. Fixed, so sums never depend on the thread count.
constexpr std::ptrdiff_t kBlock = 512;
/// Normals may deviate this much from unit length (float32 round-off, user-made surfels).
constexpr double kUnitTolerance = 1e-3;
/// The initial rotation block may deviate this much from orthonormal before we refuse it.
constexpr double kRigidTolerance = 1e-3;
/// Degrees to radians exactly as Python's math.radians computes it (x * (pi / 180)), so that the
/// angles of RefineConfig give the same bits here as they did converted in Python.
constexpr double kDegToRad = 3.14159265358979323846 / 180.0;
/// LDLT pivots below this share of their block's largest diagonal entry count as zero (see
/// solve_step).
constexpr double kPivotTolerance = 1e-12;
/// Smallest plane_epsilon accepted (see validate).
constexpr double kMinPlaneEpsilon = 1e-12;
/// What refine() derives from the parameters once.
struct Derived {
  double min_normal_cosine = 0.0;  ///< cos(max_normal_angle_deg), clamped to [0, 1]
  double rotation_epsilon = 0.0;   ///< radians
};

Derived derive(const RefineParams& p) {
  Derived d;
  d.min_normal_cosine = std::max(0.0, std::min(1.0, std::cos(p.max_normal_angle_deg * kDegToRad)));
  d.rotation_epsilon = p.rotation_epsilon_deg * kDegToRad;
  return d;
}

/// Per-block partial sums of one correspondence pass.
struct BlockSum {
  Matrix6d H = Matrix6d::Zero();
  Vector6d b = Vector6d::Zero();
  std::size_t pairs = 0;    ///< weighted pairs in the normal equations
  std::size_t inliers = 0;  ///< nearest target within inlier_distance
  double inlier_sq = 0.0;   ///< sum of squared point-to-plane residuals of the inliers

  void add(const BlockSum& o) {
    H += o.H;
    b += o.b;
    pairs += o.pairs;
    inliers += o.inliers;
    inlier_sq += o.inlier_sq;
  }
};

Eigen::Vector3d row3(const float* data, std::size_t i) {
  const float* r = data + 3 * i;
  return {static_cast<double>(r[0]), static_cast<double>(r[1]), static_cast<double>(r[2])};
}

void validate_surfels(const SurfelsView& s, const std::string& name) {
  if (s.size == 0) throw std::invalid_argument(name + " has no surfels");
  if (s.positions == nullptr || s.normals == nullptr || s.weights == nullptr) {
    throw std::invalid_argument(name + ": positions, normals and weights are required");
  }
  for (std::size_t i = 0; i < s.size; ++i) {
    const Eigen::Vector3d p = row3(s.positions, i);
    const Eigen::Vector3d n = row3(s.normals, i);
    if (!p.allFinite()) throw std::invalid_argument(name + " positions must be finite");
    if (!n.allFinite() || std::abs(n.norm() - 1.0) > kUnitTolerance) {
      throw std::invalid_argument(name + " normals must be finite unit vectors");
    }
    const double w = s.weights[i];
    if (!std::isfinite(w) || w < 0.0) {
      throw std::invalid_argument(name + " weights must be finite and non-negative");
    }
  }
}

void require(bool ok, const std::string& message) {
  if (!ok) throw std::invalid_argument(message);
}

bool positive_finite(double v) { return std::isfinite(v) && v > 0.0; }

void validate(const RefineParams& p) {
  require(positive_finite(p.max_correspondence_distance),
          "max_correspondence_distance must be positive and finite");
  require(positive_finite(p.inlier_distance), "inlier_distance must be positive and finite");
  if (p.kernel != RobustKernel::None) {
    require(positive_finite(p.kernel_scale), "kernel_scale must be positive and finite");
    require(std::isfinite(p.kernel_scale_initial) && p.kernel_scale_initial >= p.kernel_scale,
            "kernel_scale_initial must be finite and at least kernel_scale");
    require(std::isfinite(p.kernel_anneal) && p.kernel_anneal > 0.0 && p.kernel_anneal <= 1.0,
            "kernel_anneal must lie in (0, 1]");
  }
  require(p.max_normal_angle_deg >= 0.0 && p.max_normal_angle_deg <= 90.0,
          "max_normal_angle_deg must lie in [0, 90]");
  if (p.residual == ResidualType::PlaneToPlane) {
    // Below ~1e-300 the covariance's inverse overflows and every pair's step vanishes (the pose
    // stayed put, reported converged); no variance ratio that small means anything.
    require(p.plane_epsilon >= kMinPlaneEpsilon && p.plane_epsilon <= 1.0,
            "plane_epsilon must lie in [1e-12, 1]");
  }
  require(p.max_iterations >= 0, "max_iterations must be non-negative");
  require(p.rotation_epsilon_deg >= 0.0 && p.rotation_epsilon_deg <= 180.0,
          "rotation_epsilon_deg must lie in [0, 180]");
  require(std::isfinite(p.translation_epsilon) && p.translation_epsilon >= 0.0,
          "translation_epsilon must be finite and non-negative");
  require(p.min_correspondences >= 6, "min_correspondences must be at least 6 (six unknowns)");
}

/// The initial pose with its rotation block projected onto SO(3) (nearest rotation, SVD).
Eigen::Matrix4d rigid_from(const Eigen::Matrix4d& T) {
  require(T.allFinite(), "initial must be finite");
  require((T.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() < 1e-9,
          "initial must have last row (0, 0, 0, 1)");
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const double ortho = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  require(ortho < kRigidTolerance && R.determinant() > 0.0,
          "initial must be a rigid transform (its 3x3 block a rotation)");
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix4d out = T;
  out.topLeftCorner<3, 3>() = svd.matrixU() * svd.matrixV().transpose();
  out.row(3) << 0, 0, 0, 1;
  return out;
}

double kernel_weight(RobustKernel kernel, double r, double scale) {
  switch (kernel) {
    case RobustKernel::Huber: {
      const double a = std::abs(r);
      return a <= scale ? 1.0 : scale / a;
    }
    case RobustKernel::GemanMcClure: {
      const double s2 = scale * scale;
      const double q = s2 / (s2 + r * r);
      return q * q;
    }
    case RobustKernel::None:
      break;
  }
  return 1.0;
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return m;
}

/// The float squared radius the correspondence search of a query at `pm` needs so that it
/// finds what an unbounded search would whenever that matters: every target whose double
/// distance is within `reach` (the larger of the pair gate and the inlier distance). The float
/// distance differs from the double one by the rounding of the query and of the float sums,
/// ~1e-7 of |pm| and of the distance; the margin (1e-6 of |pm|, 1e-5 relative) is ten times
/// that, so the bounded answer is the unbounded one bit for bit whenever it lies within reach,
/// and beyond reach the unbounded one had no effect. Infinite for a non-finite query.
float search_bound(double reach, const Eigen::Vector3d& pm) noexcept {
  const double r = reach + 1e-6 * pm.cwiseAbs().maxCoeff() + 1e-9;
  const double bound = r * r * (1.0 + 1e-5);
  if (!(bound < static_cast<double>(std::numeric_limits<float>::max())))
    return std::numeric_limits<float>::infinity();  // NaN or out of float range: unbounded
  return std::nextafter(static_cast<float>(bound), std::numeric_limits<float>::infinity());
}

/// The sums of one block of source surfels [begin, begin + count) under T: serial, in source
/// order, allocation-free (called inside the parallel loop; it cannot throw).
BlockSum block_sum(const SurfelsView& source, const SurfelsView& target,
                   const detail::NearestTree& tree, const Eigen::Matrix3d& R,
                   const Eigen::Vector3d& t, const RefineParams& p, const Derived& derived,
                   double scale, std::size_t begin, std::size_t count,
                   std::size_t* hints) noexcept {
  const double max_d2 = p.max_correspondence_distance * p.max_correspondence_distance;
  const double inlier_d2 = p.inlier_distance * p.inlier_distance;
  // Farther than this a target is neither a pair nor an inlier.
  const double reach = std::max(p.max_correspondence_distance, p.inlier_distance);
  BlockSum s;
  for (std::size_t i = begin; i < begin + count; ++i) {
    const Eigen::Vector3d pm = R * row3(source.positions, i) + t;
    const float query[3] = {static_cast<float>(pm.x()), static_cast<float>(pm.y()),
                            static_cast<float>(pm.z())};
    const std::size_t k = tree.nearest(query, hints[i], search_bound(reach, pm));
    hints[i] = k;  // this block's own surfels only: no other thread writes them
    if (k == detail::NearestTree::kNone)
      continue;  // nothing within reach, or a NaN query: no pair, no inlier
    const Eigen::Vector3d q = row3(target.positions, k);
    const Eigen::Vector3d nq = row3(target.normals, k);
    const Eigen::Vector3d d = pm - q;
    const double d2 = d.squaredNorm();  // in double: the float32 search distance is coarser
    if (d2 <= inlier_d2) {
      const double r = nq.dot(d);
      ++s.inliers;
      s.inlier_sq += r * r;
    }
    if (d2 > max_d2) continue;
    const double w_pair =
        static_cast<double>(source.weights[i]) * static_cast<double>(target.weights[k]);
    if (!(w_pair > 0.0)) continue;
    Eigen::Vector3d np = R * row3(source.normals, i);
    const double cosine = np.dot(nq);
    if (std::abs(cosine) < derived.min_normal_cosine) continue;
    if (cosine < 0.0) np = -np;  // orient as the target: both face their sensor

    if (p.residual == ResidualType::PlaneToPlane) {
      // Surfel covariances: eps along the normal, 1 across; scaled so that for parallel
      // normals r^2 ~ (n . d)^2 in square metres and the kernel scale keeps its meaning.
      const double e = p.plane_epsilon;
      const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
      const Eigen::Matrix3d C = (2.0 * I - nq * nq.transpose() - np * np.transpose()) +
                                e * (nq * nq.transpose() + np * np.transpose());
      const Eigen::Matrix3d M = (2.0 * e) * C.inverse();
      const double r2 = d.dot(M * d);
      const double w = w_pair * kernel_weight(p.kernel, std::sqrt(r2), scale);
      if (!(w > 0.0)) continue;
      Eigen::Matrix<double, 3, 6> J;
      J.leftCols<3>() = -skew(pm);
      J.rightCols<3>() = I;
      const Eigen::Matrix<double, 6, 3> JtM = J.transpose() * M;
      s.H.noalias() += w * JtM * J;
      s.b.noalias() += w * JtM * d;
    } else {
      Vector6d J;
      double r;
      if (p.residual == ResidualType::Symmetric) {
        const Eigen::Vector3d ns = np + nq;
        const double len = ns.norm();  // >= sqrt(2): the normals agree in sign
        r = ns.dot(d) / len;
        J.head<3>() = (pm.cross(ns) + np.cross(d)) / len;
        J.tail<3>() = ns / len;
      } else {
        r = nq.dot(d);
        J.head<3>() = pm.cross(nq);
        J.tail<3>() = nq;
      }
      const double w = w_pair * kernel_weight(p.kernel, r, scale);
      if (!(w > 0.0)) continue;
      s.H.noalias() += w * J * J.transpose();
      s.b.noalias() += (w * r) * J;
    }
    ++s.pairs;
  }
  return s;
}

/// Pairs every source surfel with its nearest target surfel under T and accumulates, per block
/// of kBlock source surfels, the weighted normal equations (at kernel scale `scale`) and the
/// inlier statistics. One parallel loop; `blocks` and `hints` (each source surfel's neighbour in
/// the previous pass, which starts its search; kNone at first) are allocated by the caller.
void correspondence_pass(const SurfelsView& source, const SurfelsView& target,
                         const detail::NearestTree& tree, const Eigen::Matrix4d& T,
                         const RefineParams& p, const Derived& derived, double scale, int nt,
                         std::vector<BlockSum>& blocks, std::vector<std::size_t>& hints) {
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const Eigen::Vector3d t = T.topRightCorner<3, 1>();
  const auto n = static_cast<std::ptrdiff_t>(source.size);
  const auto num_blocks = static_cast<std::ptrdiff_t>(blocks.size());
  // block_sum cannot throw; the capture keeps that true for any future change (an exception
  // leaving an OpenMP region calls std::terminate and would kill the interpreter).
  std::exception_ptr error;
#pragma omp parallel for num_threads(nt) schedule(dynamic, 2)
  for (std::ptrdiff_t blk = 0; blk < num_blocks; ++blk) {
    try {
      const std::ptrdiff_t begin = blk * kBlock;
      const auto count = static_cast<std::size_t>(std::min(kBlock, n - begin));
      blocks[static_cast<std::size_t>(blk)] =
          block_sum(source, target, tree, R, t, p, derived, scale, static_cast<std::size_t>(begin),
                    count, hints.data());
    } catch (...) {
#pragma omp critical(surfelcore_refine_error)
      if (!error) error = std::current_exception();
    }
  }
  if (error) std::rethrow_exception(error);
}

BlockSum ordered_sum(const std::vector<BlockSum>& blocks) {
  BlockSum total;
  for (const BlockSum& b : blocks) total.add(b);
  return total;
}

/// The Gauss-Newton step H xi = rhs from H's LDLT: Eigen's own solve, except that a pivot below
/// kPivotTolerance of the largest diagonal entry of H in its own unit block (rotation, rad^2
/// terms, or translation, m^2 terms) counts as zero (no step along it), where Eigen divides by
/// anything above the smallest normal double. A direction the pairs do not constrain (along a
/// plane) has an exactly zero pivot only while the pose is exact; after one update rounding
/// leaves ~1e-30 there, and dividing by it threw the pose kilometres (the symmetric residual on
/// a plane). Per block, because the rotation terms grow with the squared distance from the
/// origin: against the largest pivot overall, a cloud 10 km away would lose its translation.
/// A well-posed system's pivots are far above the bound, and the operations are Eigen's, so its
/// steps are the same bit for bit.
Vector6d solve_step(const Eigen::LDLT<Matrix6d>& ldlt, const Matrix6d& H, const Vector6d& rhs) {
  Vector6d x = ldlt.transpositionsP() * rhs;
  ldlt.matrixL().solveInPlace(x);
  const Vector6d d = ldlt.vectorD();
  // Pivot i belongs to the unknown that the transpositions moved to row i.
  Vector6d unknown;
  unknown << 0, 1, 2, 3, 4, 5;
  unknown = ldlt.transpositionsP() * unknown;
  const double block_max[2] = {H.diagonal().head<3>().cwiseAbs().maxCoeff(),
                               H.diagonal().tail<3>().cwiseAbs().maxCoeff()};
  for (int i = 0; i < 6; ++i) {
    const double scale = block_max[unknown(i) < 3 ? 0 : 1];
    const double tolerance = std::max(std::numeric_limits<double>::min(), kPivotTolerance * scale);
    if (std::abs(d(i)) > tolerance)
      x(i) /= d(i);
    else
      x(i) = 0.0;
  }
  ldlt.matrixU().solveInPlace(x);
  return ldlt.transpositionsP().transpose() * x;
}

/// [exp(dtheta) | dt]: the left update for the step xi = (dtheta, dt).
Eigen::Matrix4d se3_update(const Vector6d& xi) {
  Eigen::Matrix4d U = Eigen::Matrix4d::Identity();
  const Eigen::Vector3d w = xi.head<3>();
  const double angle = w.norm();
  if (angle > 0.0) U.topLeftCorner<3, 3>() = Eigen::AngleAxisd(angle, w / angle).toRotationMatrix();
  U.topRightCorner<3, 1>() = xi.tail<3>();
  return U;
}

}  // namespace

namespace {

/// One refinement from `initial` (parameters and surfels already validated).
RefineOutput refine_from(const SurfelsView& source, const SurfelsView& target,
                         const detail::NearestTree& tree, const Eigen::Matrix4d& initial,
                         const RefineParams& params, const Derived& derived, int nt,
                         std::vector<BlockSum>& blocks, std::vector<std::size_t>& hints) {
  Eigen::Matrix4d T = rigid_from(initial);
  std::fill(hints.begin(), hints.end(),
            detail::NearestTree::kNone);  // nothing carries over from a start
  const bool robust = params.kernel != RobustKernel::None;
  const double final_scale = robust ? params.kernel_scale : 0.0;

  RefineOutput out;
  double scale = robust ? params.kernel_scale_initial : 0.0;
  for (int it = 0; it < params.max_iterations; ++it) {
    correspondence_pass(source, target, tree, T, params, derived, scale, nt, blocks, hints);
    const BlockSum sum = ordered_sum(blocks);
    if (sum.pairs < params.min_correspondences) break;  // degenerate: keep the last good pose
    const Eigen::LDLT<Matrix6d> ldlt(sum.H);
    if (ldlt.info() != Eigen::Success) break;
    const Vector6d xi = solve_step(ldlt, sum.H, -sum.b);
    if (!xi.allFinite()) break;
    const Eigen::Matrix4d next = se3_update(xi) * T;
    if (!next.allFinite()) break;
    T = next;
    T.row(3) << 0, 0, 0, 1;
    ++out.iterations;
    const bool at_final_scale = !robust || scale <= final_scale;
    if (at_final_scale && xi.head<3>().norm() < derived.rotation_epsilon &&
        xi.tail<3>().norm() < params.translation_epsilon) {
      out.converged = true;
      break;
    }
    if (robust) scale = std::max(final_scale, scale * params.kernel_anneal);
  }

  // Statistics at the returned pose.
  correspondence_pass(source, target, tree, T, params, derived, final_scale, nt, blocks, hints);
  const BlockSum sum = ordered_sum(blocks);
  out.transformation = T;
  out.num_correspondences = sum.pairs;
  out.num_inliers = sum.inliers;
  out.fitness = static_cast<double>(sum.inliers) / static_cast<double>(source.size);
  out.rmse = sum.inliers > 0 ? std::sqrt(sum.inlier_sq / static_cast<double>(sum.inliers)) : 0.0;
  return out;
}

/// Every check of refine()'s inputs, before any work.
void validate_inputs(const SurfelsView& source, const SurfelsView& target,
                     const std::vector<Eigen::Matrix4d>& initials, const RefineParams& params) {
  validate(params);
  validate_surfels(source, "source");
  validate_surfels(target, "target");
  for (const auto& initial : initials) rigid_from(initial);  // every start checked before work
}

/// refine() on checked inputs.
std::vector<RefineOutput> refine_checked(const SurfelsView& source, const SurfelsView& target,
                                         const detail::NearestTree& tree,
                                         const std::vector<Eigen::Matrix4d>& initials,
                                         const RefineParams& params) {
  const int nt = resolve_num_threads(params.num_threads);
  const Derived derived = derive(params);
  // Everything the parallel passes need is allocated here, once for every start.
  const auto n = static_cast<std::ptrdiff_t>(source.size);
  std::vector<BlockSum> blocks(static_cast<std::size_t>((n + kBlock - 1) / kBlock));
  std::vector<std::size_t> hints(source.size);
  std::vector<RefineOutput> out;
  out.reserve(initials.size());
  for (const auto& initial : initials) {
    out.push_back(refine_from(source, target, tree, initial, params, derived, nt, blocks, hints));
  }
  return out;
}

}  // namespace

TargetTree::TargetTree(const float* positions, std::size_t size)
    : positions_(positions), size_(size) {
  if (size == 0) throw std::invalid_argument("target must contain at least one surfel");
  tree_ = std::make_unique<detail::NearestTree>(positions, size);
}

TargetTree::~TargetTree() = default;

std::vector<RefineOutput> refine(const SurfelsView& source, const SurfelsView& target,
                                 const std::vector<Eigen::Matrix4d>& initials,
                                 const RefineParams& params) {
  validate_inputs(source, target, initials, params);
  const detail::NearestTree tree(target.positions, target.size);
  return refine_checked(source, target, tree, initials, params);
}

std::vector<RefineOutput> refine(const SurfelsView& source, const SurfelsView& target,
                                 const TargetTree& tree,
                                 const std::vector<Eigen::Matrix4d>& initials,
                                 const RefineParams& params) {
  validate_inputs(source, target, initials, params);
  if (!tree.indexes(target.positions, target.size)) {
    throw std::invalid_argument("target tree was built on other positions than the target's");
  }
  return refine_checked(source, target, tree.tree(), initials, params);
}

RefineOutput refine(const SurfelsView& source, const SurfelsView& target,
                    const Eigen::Matrix4d& initial, const RefineParams& params) {
  return refine(source, target, std::vector<Eigen::Matrix4d>{initial}, params).front();
}

}  // namespace surfelcore
