// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include "surfelcore/radius.hpp"
#include "surfelcore/types.hpp"

namespace surfelcore {

enum class RadiusMode { Perspective, Density };

/// Every knob of the surfel pipeline. The values come from Python (surfelcore/config.py is the
/// one place defaults live); the C++ side deliberately has no defaults of its own that matter.
struct SurfelParams {
  double voxel_size = 0.0;
  int k = 0;
  std::size_t num_surfels = 0;  ///< 0: keep every surfel
  std::uint64_t seed = 0;
  Eigen::Vector3d sensor_origin = Eigen::Vector3d::Zero();
  RadiusParams radius;
  RadiusMode radius_mode = RadiusMode::Perspective;
  double density_scale = 0.0;
  /// gamma = clamp(intensity / intensity_scale, 0, 1); 0: by intensity_scale_for (radius.hpp)
  /// from the input's largest finite intensity.
  double intensity_scale = 0.0;
  int num_threads = 0;
};

struct StageTimings {
  double downsample = 0.0, index = 0.0, knn_pca = 0.0, radius = 0.0, sampling = 0.0;
};

struct SurfelCloud {
  Points3f positions;  ///< (m, 3) float32
  Points3f normals;    ///< (m, 3) float32, unit, facing the sensor
  std::vector<float> radii;
  std::vector<float> intensity;  ///< mean raw intensity per surfel (empty when none given)
  std::vector<std::uint8_t> valid;
  std::size_t num_input = 0, num_skipped = 0, num_voxels = 0;
  StageTimings timings;
};

/// @brief The whole pipeline: voxel downsampling, KNN + PCA normals, radius, optional FPS.
/// @throws std::invalid_argument naming the offending parameter.
template <typename T>
SurfelCloud make_surfels(const PointsView<T>& points, const ValuesView<T>& intensity,
                         const SurfelParams& params);

}  // namespace surfelcore
