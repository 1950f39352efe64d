// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// KNN and PCA normals: exact against brute force, and bitwise the same for every thread count.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <vector>

#include "surfelcore/normals.hpp"
#include "surfelcore/voxel_grid.hpp"
#include "test_support.hpp"

namespace surfelcore {
namespace {

/// The voxel centroids of the real KITTI scan (empty when it is absent).
Points3f real_cloud() {
  const std::vector<float> scan = test::read_scan("kitti/000000.bin");
  if (scan.empty()) return {};
  const PointsView<float> points{scan.data(), scan.size() / 4, 4, 1};
  return voxel_downsample(points, ValuesView<float>{}, 0.3, 1).local;
}

TEST(KnnIndex, MatchesBruteForce) {
  test::Lcg rng(3);
  Points3f cloud(3 * 2000);
  for (auto& v : cloud) v = static_cast<float>(rng.uniform(-5.0, 5.0));
  Points3f queries(3 * 300);
  for (auto& v : queries) v = static_cast<float>(rng.uniform(-6.0, 6.0));
  const int k = 6;
  const KnnIndex index(cloud.data(), cloud.size() / 3);
  std::vector<std::int64_t> nn(queries.size() / 3 * k);
  std::vector<float> d2(nn.size());
  index.search(queries.data(), queries.size() / 3, k, nn.data(), d2.data(), 2);
  for (std::size_t q = 0; q < queries.size() / 3; ++q) {
    std::vector<float> all(cloud.size() / 3);
    for (std::size_t i = 0; i < all.size(); ++i) {
      float s = 0.0f;
      for (int a = 0; a < 3; ++a) {
        const float diff = queries[3 * q + a] - cloud[3 * i + a];
        s += diff * diff;
      }
      all[i] = s;
    }
    std::sort(all.begin(), all.end());
    for (int j = 0; j < k; ++j) EXPECT_FLOAT_EQ(d2[q * k + j], all[static_cast<std::size_t>(j)]);
  }
}

TEST(KnnIndex, SerialEqualsOpenMP) {
  const Points3f cloud = real_cloud();
  if (cloud.empty()) GTEST_SKIP() << "no real scan in " << test::data_dir();
  const std::size_t n = cloud.size() / 3;
  const KnnIndex index(cloud.data(), n);
  const int k = 16;
  std::vector<std::int64_t> nn1(n * k), nn(n * k);
  std::vector<float> d1(n * k), d(n * k);
  index.search(cloud.data(), n, k, nn1.data(), d1.data(), 1);
  for (const int nt : test::parallel_thread_counts()) {
    SCOPED_TRACE(nt);
    index.search(cloud.data(), n, k, nn.data(), d.data(), nt);
    EXPECT_EQ(nn1, nn);
    EXPECT_EQ(d1, d);
  }
}

TEST(EstimateNormals, SerialEqualsOpenMP) {
  const Points3f cloud = real_cloud();
  if (cloud.empty()) GTEST_SKIP() << "no real scan in " << test::data_dir();
  const Eigen::Vector3d sensor(0.0, 0.0, 0.0);
  const NormalsResult serial = estimate_normals(cloud, 16, sensor, 1);
  ASSERT_EQ(serial.normals.size(), cloud.size());
  for (const int nt : test::parallel_thread_counts()) {
    SCOPED_TRACE(nt);
    const NormalsResult r = estimate_normals(cloud, 16, sensor, nt);
    EXPECT_EQ(serial.normals, r.normals);
    EXPECT_EQ(serial.valid, r.valid);
    EXPECT_EQ(serial.mean_spacing, r.mean_spacing);
  }
}

TEST(EstimateNormals, APlaneGivesItsNormalFacingTheSensor) {
  // A noise-free tilted plane through (0, 0, -2) with normal n; the sensor above it.
  const Eigen::Vector3d n = Eigen::Vector3d(0.2, -0.1, 1.0).normalized();
  const Eigen::Vector3d u = n.unitOrthogonal();
  const Eigen::Vector3d v = n.cross(u);
  test::Lcg rng(5);
  Points3f cloud;
  for (int i = 0; i < 3000; ++i) {
    const Eigen::Vector3d p =
        Eigen::Vector3d(0, 0, -2) + rng.uniform(-4, 4) * u + rng.uniform(-4, 4) * v;
    for (int a = 0; a < 3; ++a) cloud.push_back(static_cast<float>(p[a]));
  }
  const NormalsResult r = estimate_normals(cloud, 12, Eigen::Vector3d::Zero(), 2);
  for (std::size_t i = 0; i < cloud.size() / 3; ++i) {
    ASSERT_EQ(r.valid[i], 1u) << i;
    const Eigen::Vector3d got(r.normals[3 * i], r.normals[3 * i + 1], r.normals[3 * i + 2]);
    EXPECT_GT(got.dot(n), 1.0 - 1e-5) << i;  // sensor at the origin: above the plane, +n
  }
}

}  // namespace
}  // namespace surfelcore
