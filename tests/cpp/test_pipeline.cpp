// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The whole pipeline's argument errors: the core names the parameter at fault itself, so that no
// caller has to recognise and reword one of its messages.
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "surfelcore/pipeline.hpp"
#include "surfelcore/voxel_grid.hpp"
#include "test_support.hpp"

namespace surfelcore {
namespace {

/// 200 float64 points in [5, 15)^3: well inside one voxel of any huge grid.
std::vector<double> small_cloud() {
  test::Lcg rng(11);
  std::vector<double> xyz(3 * 200);
  for (auto& v : xyz) v = rng.uniform(5.0, 15.0);
  return xyz;
}

SurfelParams density_params(double voxel_size) {
  SurfelParams p;
  p.voxel_size = voxel_size;
  p.k = 3;
  p.radius_mode = RadiusMode::Density;
  p.density_scale = 1.0;
  p.num_threads = 1;
  return p;
}

/// The message of the std::invalid_argument that make_surfels throws ("" when it throws none).
std::string make_surfels_error(const std::vector<double>& xyz, double voxel_size) {
  const PointsView<double> points{xyz.data(), xyz.size() / 3, 3, 1};
  try {
    make_surfels(points, ValuesView<double>{}, density_params(voxel_size));
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(MakeSurfels, AVoxelSizeThatOverflowsTheFloat32LocalFrameNamesVoxelSize) {
  // Positive and finite, so voxel_size passes every argument check, but the grid's centre is
  // half a voxel out: the points' float32 coordinates relative to it overflow. The neighbour
  // search then blamed the points ("points: every coordinate must be finite"), which are finite.
  const std::vector<double> xyz = small_cloud();
  for (const auto& [voxel_size, shown] :
       std::vector<std::pair<double, std::string>>{{7e38, "7e+38"}, {1e300, "1e+300"}}) {
    SCOPED_TRACE(shown);
    EXPECT_EQ(make_surfels_error(xyz, voxel_size),
              "voxel_size (" + shown +
                  " m) is too large: the voxel grid's local coordinates overflow float32 (the "
                  "neighbour search takes voxel_size up to 2e17 m)");
  }
}

TEST(MakeSurfels, AVoxelSizeWithinFloat32KeepsTheNeighbourSearchsMessage) {
  // Finite local coordinates beyond 1e17 m: the neighbour search's own refusal, which already
  // names voxel_size; and an ordinary voxel size works.
  const std::vector<double> xyz = small_cloud();
  EXPECT_NE(make_surfels_error(xyz, 1e20).find("voxel_size above 2e17 m"), std::string::npos);
  EXPECT_EQ(make_surfels_error(xyz, 1.0), "");
}

TEST(VoxelDownsample, AHugeVoxelSizeStillGivesFiniteCentroids) {
  // The check belongs to the pipeline, whose neighbour search reads the float32 local frame:
  // voxel_downsample's centroids are float64 in the input frame and stay exact.
  const std::vector<double> xyz = small_cloud();
  const PointsView<double> points{xyz.data(), xyz.size() / 3, 3, 1};
  const VoxelCloud v = voxel_downsample(points, ValuesView<double>{}, 1e300, 1);
  ASSERT_EQ(v.size(), 1u);
  for (const double c : v.centroids) EXPECT_TRUE(std::isfinite(c));
}

}  // namespace
}  // namespace surfelcore
