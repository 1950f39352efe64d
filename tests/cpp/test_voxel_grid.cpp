// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Voxel downsampling: results bitwise the same for every thread count (as small_gicp tests its
// preprocessing), on a real scan and on a synthetic cloud that spans many hash blocks.
#include <gtest/gtest.h>

#include <stdexcept>
#include <vector>

#include "surfelcore/voxel_grid.hpp"
#include "test_support.hpp"

namespace surfelcore {
namespace {

void expect_same(const VoxelCloud& a, const VoxelCloud& b) {
  EXPECT_EQ(a.local, b.local);
  EXPECT_EQ(a.centroids, b.centroids);
  EXPECT_EQ(a.intensity, b.intensity);
  EXPECT_EQ(a.counts, b.counts);
  EXPECT_EQ(a.origin, b.origin);
  EXPECT_EQ(a.num_skipped, b.num_skipped);
  EXPECT_EQ(a.max_intensity, b.max_intensity);
}

TEST(VoxelDownsample, SerialEqualsOpenMPOnARealScan) {
  const std::vector<float> scan = test::read_scan("kitti/000000.bin");
  if (scan.empty()) GTEST_SKIP() << "no real scan at " << test::data_dir() << "/kitti/000000.bin";
  const std::size_t n = scan.size() / 4;
  const PointsView<float> points{scan.data(), n, 4, 1};
  const ValuesView<float> intensity{scan.data() + 3, n, 4};
  const VoxelCloud serial = voxel_downsample(points, intensity, 0.3, 1);
  ASSERT_GT(serial.size(), 10000u);
  for (const int nt : test::parallel_thread_counts()) {
    SCOPED_TRACE(nt);
    expect_same(serial, voxel_downsample(points, intensity, 0.3, nt));
  }
}

TEST(VoxelDownsample, SerialEqualsOpenMPOnASyntheticCloudFarFromTheOrigin) {
  // 100k float64 points 1e5 m from the origin: many 8192-row blocks whose sums must be added in
  // block order, and centroids whose float64 sums would show any reordering.
  test::Lcg rng(7);
  std::vector<double> xyz;
  std::vector<double> value;
  for (int i = 0; i < 100000; ++i) {
    xyz.push_back(1e5 + rng.uniform(-20.0, 20.0));
    xyz.push_back(-3e4 + rng.uniform(-20.0, 20.0));
    xyz.push_back(rng.uniform(-2.0, 2.0));
    value.push_back(rng.uniform(0.0, 255.0));
  }
  const PointsView<double> points{xyz.data(), value.size(), 3, 1};
  const ValuesView<double> intensity{value.data(), value.size(), 1};
  const VoxelCloud serial = voxel_downsample(points, intensity, 0.5, 1);
  std::uint64_t total = 0;
  for (const auto c : serial.counts) total += c;
  EXPECT_EQ(total, value.size());  // every point in exactly one voxel
  for (const int nt : test::parallel_thread_counts()) {
    SCOPED_TRACE(nt);
    expect_same(serial, voxel_downsample(points, intensity, 0.5, nt));
  }
}

TEST(VoxelDownsample, RefusesANonPositiveVoxelSize) {
  const std::vector<float> xyz{1.0f, 2.0f, 3.0f};
  const PointsView<float> points{xyz.data(), 1, 3, 1};
  EXPECT_THROW(voxel_downsample(points, ValuesView<float>{}, 0.0, 1), std::invalid_argument);
}

}  // namespace
}  // namespace surfelcore
