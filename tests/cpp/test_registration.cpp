// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The fine alignment: bitwise the same for every thread count, a known small transform
// recovered on a synthetic scene, parameters validated.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>
#include <vector>

#include "surfelcore/nearest_tree.hpp"
#include "surfelcore/registration.hpp"
#include "test_support.hpp"

namespace surfelcore {
namespace {

/// Surfels with exact normals: planes sampled on a grid. Owns the arrays a SurfelsView borrows.
struct Scene {
  std::vector<float> positions, normals, weights;

  SurfelsView view() const { return {positions.data(), normals.data(), weights.data(), size()}; }
  std::size_t size() const { return weights.size(); }

  /// The rectangle origin + a*u + b*v, a in [0, la], b in [0, lb], on a grid of `step` shifted
  /// by `shift` (two scans of one scene sample it at different places).
  void add_plane(const Eigen::Vector3d& origin, const Eigen::Vector3d& u, const Eigen::Vector3d& v,
                 double la, double lb, double step, double shift) {
    const Eigen::Vector3d n = u.cross(v).normalized();
    for (double a = shift; a <= la; a += step) {
      for (double b = shift; b <= lb; b += step) {
        const Eigen::Vector3d p = origin + a * u + b * v;
        for (int i = 0; i < 3; ++i) {
          positions.push_back(static_cast<float>(p[i]));
          normals.push_back(static_cast<float>(n[i]));
        }
        weights.push_back(1.0f);
      }
    }
  }

  /// Every position and normal moved by T (the scene seen from another pose).
  Scene transformed(const Eigen::Matrix4d& T) const {
    Scene out = *this;
    const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
    for (std::size_t i = 0; i < size(); ++i) {
      const Eigen::Vector3d p(positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]);
      const Eigen::Vector3d n(normals[3 * i], normals[3 * i + 1], normals[3 * i + 2]);
      const Eigen::Vector3d q = R * p + T.topRightCorner<3, 1>();
      const Eigen::Vector3d m = (R * n).normalized();
      for (int a = 0; a < 3; ++a) {
        out.positions[3 * i + a] = static_cast<float>(q[a]);
        out.normals[3 * i + a] = static_cast<float>(m[a]);
      }
    }
    return out;
  }
};

/// A street-like room: floor, four walls of different lengths, a tilted ramp and a box, so
/// that every rotation and translation is constrained and no symmetry maps it onto itself.
Scene room(double step, double shift) {
  Scene s;
  const Eigen::Vector3d x = Eigen::Vector3d::UnitX(), y = Eigen::Vector3d::UnitY(),
                        z = Eigen::Vector3d::UnitZ();
  s.add_plane({-12, -8, 0}, x, y, 24, 16, step, shift);  // floor
  s.add_plane({-12, -8, 0}, y, z, 16, 3, step, shift);   // wall x = -12
  s.add_plane({12, -8, 0}, z, y, 3, 10, step, shift);    // wall x = 12, shorter
  s.add_plane({-12, -8, 0}, z, x, 3, 24, step, shift);   // wall y = -8
  s.add_plane({-6, 8, 0}, x, z, 14, 4, step, shift);     // wall y = 8, offset
  s.add_plane({2, -3, 0}, Eigen::Vector3d(1, 0, 0.4).normalized(), y, 5, 3, step, shift);  // ramp
  s.add_plane({-4, 2, 0}, z, x, 2, 2, step, shift);  // box faces
  s.add_plane({-4, 2, 0}, y, z, 2, 2, step, shift);
  s.add_plane({-4, 2, 2}, x, y, 2, 2, step, shift);
  return s;
}

Eigen::Matrix4d small_transform() {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() =
      Eigen::AngleAxisd(2.0 * M_PI / 180.0, Eigen::Vector3d(0.2, 0.3, 1.0).normalized())
          .toRotationMatrix();
  T.topRightCorner<3, 1>() << 0.15, -0.1, 0.05;
  return T;
}

double rotation_error_deg(const Eigen::Matrix4d& A, const Eigen::Matrix4d& B) {
  const Eigen::Matrix3d E = A.topLeftCorner<3, 3>().transpose() * B.topLeftCorner<3, 3>();
  return Eigen::AngleAxisd(E).angle() * 180.0 / M_PI;
}

void expect_same(const RefineOutput& a, const RefineOutput& b) {
  EXPECT_EQ(a.transformation, b.transformation);  // bitwise
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.converged, b.converged);
  EXPECT_EQ(a.fitness, b.fitness);
  EXPECT_EQ(a.rmse, b.rmse);
  EXPECT_EQ(a.num_inliers, b.num_inliers);
  EXPECT_EQ(a.num_correspondences, b.num_correspondences);
}

/// The smallest (float distance, index) over every point: what the tree must return.
std::size_t brute_nearest(const std::vector<float>& pts, const float* q) {
  std::size_t best = detail::NearestTree::kNone;
  float best_d2 = std::numeric_limits<float>::infinity();
  for (std::size_t i = 0; i < pts.size() / 3; ++i) {
    const float d2 = detail::distance2(q, pts.data() + 3 * i);
    if (d2 < best_d2 || (d2 == best_d2 && i < best)) {
      best_d2 = d2;
      best = i;
    }
  }
  return best;
}

TEST(NearestTree, IsExactAndAHintNeverChangesTheAnswer) {
  // A grid (many equidistant neighbours), the same grid again (duplicates: ties by index) and
  // random points; queries on grid points, between them and at random.
  std::vector<float> pts;
  for (int copy = 0; copy < 2; ++copy)
    for (int x = 0; x < 12; ++x)
      for (int y = 0; y < 12; ++y)
        for (int z = 0; z < 3; ++z) pts.insert(pts.end(), {0.5f * x, 0.5f * y, 0.5f * z});
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1.0f, 7.0f);
  for (int i = 0; i < 500; ++i) pts.insert(pts.end(), {u(rng), u(rng), 0.3f * u(rng)});
  const detail::NearestTree tree(pts.data(), pts.size() / 3);
  const std::size_t m = pts.size() / 3;
  std::uniform_int_distribution<std::size_t> any(0, m - 1);
  for (int i = 0; i < 2000; ++i) {
    float q[3];
    if (i % 3 == 0) {
      const std::size_t j = any(rng);
      for (int a = 0; a < 3; ++a) q[a] = pts[3 * j + a];
    } else if (i % 3 == 1) {
      q[0] = 0.25f * static_cast<float>(i % 25);
      q[1] = 0.25f * static_cast<float>(i % 23);
      q[2] = 0.25f * static_cast<float>(i % 5);
    } else {
      q[0] = u(rng), q[1] = u(rng), q[2] = 0.3f * u(rng);
    }
    const std::size_t expected = brute_nearest(pts, q);
    ASSERT_EQ(tree.nearest(q), expected) << "query " << i;
    for (const std::size_t hint :
         {any(rng), expected, std::size_t{0}, m - 1, m, detail::NearestTree::kNone}) {
      ASSERT_EQ(tree.nearest(q, hint), expected) << "query " << i << " hint " << hint;
    }
  }
  const float nan_query[3] = {std::nanf(""), 0.0f, 0.0f};
  EXPECT_EQ(tree.nearest(nan_query), detail::NearestTree::kNone);
  EXPECT_EQ(tree.nearest(nan_query, 3), detail::NearestTree::kNone);
  EXPECT_EQ(tree.nearest(nan_query, 3, 1.0f), detail::NearestTree::kNone);
}

TEST(NearestTree, ARadiusBoundGivesTheSameAnswerWithinItAndNoneBeyond) {
  // Queries near the cloud and far from it (where a bound saves the most), with bounds below,
  // at and above the nearest point's distance, with and without hints.
  std::vector<float> pts;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-5.0f, 5.0f);
  for (int i = 0; i < 800; ++i) pts.insert(pts.end(), {u(rng), u(rng), 0.2f * u(rng)});
  for (int copy = 0; copy < 2; ++copy)  // duplicates: ties by index within the bound too
    for (int x = 0; x < 6; ++x) pts.insert(pts.end(), {1.0f * x, 0.0f, 0.0f});
  const detail::NearestTree tree(pts.data(), pts.size() / 3);
  const std::size_t m = pts.size() / 3;
  std::uniform_int_distribution<std::size_t> any(0, m - 1);
  for (int i = 0; i < 1500; ++i) {
    const float spread = i % 2 ? 6.0f : 40.0f;
    const float q[3] = {spread * u(rng) / 5.0f, spread * u(rng) / 5.0f, u(rng)};
    const std::size_t nearest = brute_nearest(pts, q);
    const float d2 = detail::distance2(q, pts.data() + 3 * nearest);
    for (const float bound : {0.0f, 0.5f * d2, d2, std::nextafter(d2, 0.0f), 2.0f * d2 + 1.0f,
                              std::numeric_limits<float>::infinity()}) {
      const std::size_t expected = d2 <= bound ? nearest : detail::NearestTree::kNone;
      for (const std::size_t hint : {detail::NearestTree::kNone, nearest, any(rng), m}) {
        ASSERT_EQ(tree.nearest(q, hint, bound), expected)
            << "query " << i << " bound " << bound << " hint " << hint;
      }
    }
  }
}

TEST(Refine, RecoversAKnownSmallTransform) {
  const Eigen::Matrix4d T = small_transform();
  const Scene source = room(0.2, 0.0);
  const Scene target = room(0.2, 0.1).transformed(T);  // sampled elsewhere, then moved
  // Point-to-plane and symmetric residuals vanish at T for any sampling of the planes (the
  // bounds are a tenth of the 0.01 degree convergence threshold; float32 positions). The
  // plane-to-plane (GICP) cost keeps a plane_epsilon share of the in-plane offset between the
  // two samplings, which biases it by a few thousandths of a degree here: hence its bound.
  struct Case {
    ResidualType residual;
    double max_deg, max_m;
  };
  for (const Case c :
       {Case{ResidualType::PointToPlane, 1e-3, 1e-3}, Case{ResidualType::Symmetric, 1e-3, 1e-3},
        Case{ResidualType::PlaneToPlane, 0.02, 2e-3}}) {
    SCOPED_TRACE(static_cast<int>(c.residual));
    RefineParams p;
    p.residual = c.residual;
    const RefineOutput r = refine(source.view(), target.view(), Eigen::Matrix4d::Identity(), p);
    EXPECT_TRUE(r.converged);
    EXPECT_LT(rotation_error_deg(r.transformation, T), c.max_deg);
    EXPECT_LT((r.transformation.topRightCorner<3, 1>() - T.topRightCorner<3, 1>()).norm(), c.max_m);
    EXPECT_GT(r.fitness, 0.95);
  }
}

TEST(Refine, PlaneToPlaneIsExactOnTheSameSampling) {
  const Eigen::Matrix4d T = small_transform();
  const Scene source = room(0.2, 0.0);
  const RefineOutput r = refine(source.view(), source.transformed(T).view(),
                                Eigen::Matrix4d::Identity(), RefineParams{});
  EXPECT_TRUE(r.converged);
  EXPECT_LT(rotation_error_deg(r.transformation, T), 1e-3);
  EXPECT_LT((r.transformation.topRightCorner<3, 1>() - T.topRightCorner<3, 1>()).norm(), 1e-3);
}

TEST(Refine, SerialEqualsOpenMP) {
  const Scene source = room(0.15, 0.0);  // > 20 blocks of 512 surfels
  const Scene target = room(0.15, 0.07).transformed(small_transform());
  ASSERT_GT(source.size(), 20u * 512u);
  for (const ResidualType residual :
       {ResidualType::PointToPlane, ResidualType::Symmetric, ResidualType::PlaneToPlane}) {
    for (const RobustKernel kernel :
         {RobustKernel::None, RobustKernel::Huber, RobustKernel::GemanMcClure}) {
      SCOPED_TRACE(static_cast<int>(residual) * 10 + static_cast<int>(kernel));
      RefineParams p;
      p.residual = residual;
      p.kernel = kernel;
      p.num_threads = 1;
      const RefineOutput serial =
          refine(source.view(), target.view(), Eigen::Matrix4d::Identity(), p);
      EXPECT_GT(serial.iterations, 1);
      for (const int nt : test::parallel_thread_counts()) {
        p.num_threads = nt;
        expect_same(serial, refine(source.view(), target.view(), Eigen::Matrix4d::Identity(), p));
      }
    }
  }
}

TEST(Refine, AStackOfStartsEqualsSeparateCalls) {
  const Scene source = room(0.25, 0.0);
  const Scene target = room(0.25, 0.1).transformed(small_transform());
  Eigen::Matrix4d other = Eigen::Matrix4d::Identity();
  other.topRightCorner<3, 1>() << -0.3, 0.2, 0.0;
  const RefineParams p;
  const std::vector<Eigen::Matrix4d> starts{Eigen::Matrix4d::Identity(), other};
  const std::vector<RefineOutput> both = refine(source.view(), target.view(), starts, p);
  ASSERT_EQ(both.size(), 2u);
  expect_same(both[0], refine(source.view(), target.view(), Eigen::Matrix4d::Identity(), p));
  expect_same(both[1], refine(source.view(), target.view(), other, p));
}

TEST(Refine, APrebuiltTargetTreeGivesTheSameResultsAndMustIndexTheTarget) {
  const Scene source = room(0.25, 0.0);
  const Scene target = room(0.25, 0.1).transformed(small_transform());
  const RefineParams p;
  const std::vector<Eigen::Matrix4d> starts{Eigen::Matrix4d::Identity()};
  const SurfelsView t = target.view();
  const TargetTree tree(t.positions, t.size);
  EXPECT_TRUE(tree.indexes(t.positions, t.size));
  expect_same(refine(source.view(), t, tree, starts, p).front(),
              refine(source.view(), t, Eigen::Matrix4d::Identity(), p));
  // Twice against the same tree: nothing of the first call carries over.
  expect_same(refine(source.view(), t, tree, starts, p).front(),
              refine(source.view(), t, Eigen::Matrix4d::Identity(), p));
  const SurfelsView s = source.view();
  EXPECT_THROW(refine(s, s, tree, starts, p), std::invalid_argument);  // another cloud's tree
  EXPECT_THROW(TargetTree(t.positions, 0), std::invalid_argument);
}

TEST(Refine, DefaultsAreValidAndBadParametersAreRefused) {
  const Scene s = room(0.5, 0.0);
  const Eigen::Matrix4d I = Eigen::Matrix4d::Identity();
  EXPECT_NO_THROW(refine(s.view(), s.view(), I, RefineParams{}));
  const auto refused = [&](auto mutate) {
    RefineParams p;
    mutate(p);
    EXPECT_THROW(refine(s.view(), s.view(), I, p), std::invalid_argument);
  };
  refused([](RefineParams& p) { p.max_iterations = -1; });
  refused([](RefineParams& p) { p.min_correspondences = 5; });
  refused([](RefineParams& p) { p.max_correspondence_distance = 0.0; });
  refused([](RefineParams& p) { p.kernel_scale_initial = 0.01; });  // below kernel_scale
  refused([](RefineParams& p) { p.max_normal_angle_deg = 91.0; });
  refused([](RefineParams& p) { p.rotation_epsilon_deg = std::nan(""); });
  refused([](RefineParams& p) { p.plane_epsilon = 0.0; });
  refused([](RefineParams& p) { p.plane_epsilon = 1e-320; });  // overflowed the inverse
  Eigen::Matrix4d sheared = I;
  sheared(0, 1) = 0.5;
  EXPECT_THROW(refine(s.view(), s.view(), sheared, RefineParams{}), std::invalid_argument);
  EXPECT_THROW(refine(SurfelsView{}, s.view(), I, RefineParams{}), std::invalid_argument);
}

TEST(Refine, TooFewPairsKeepTheInitialPose) {
  // Target 100 m away: no pair within the gate, so no update and converged = false.
  const Scene source = room(0.5, 0.0);
  Eigen::Matrix4d far = Eigen::Matrix4d::Identity();
  far(0, 3) = 100.0;
  const Scene target = source.transformed(far);
  const RefineOutput r =
      refine(source.view(), target.view(), Eigen::Matrix4d::Identity(), RefineParams{});
  EXPECT_FALSE(r.converged);
  EXPECT_EQ(r.iterations, 0);
  EXPECT_EQ(r.transformation, Eigen::Matrix4d::Identity());
  EXPECT_EQ(r.fitness, 0.0);
}

}  // namespace
}  // namespace surfelcore
