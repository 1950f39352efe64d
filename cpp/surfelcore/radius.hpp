// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include "surfelcore/types.hpp"

namespace surfelcore {

/// A virtual perspective camera at the sensor origin, seen as a cone around its principal axis.
struct Camera {
  Eigen::Vector3d axis = Eigen::Vector3d::UnitX();  ///< unit principal axis (sensor frame)
  double half_fov = 1.0471975511965976;             ///< half opening angle in radians, < pi/2
};

struct RadiusParams {
  std::vector<Camera> cameras;
  double min_range = 1.0;  ///< rho_hat = clamp(1 / depth, 1 / max_range, 1 / min_range)
  double max_range = 120.0;
};

/// The normalisation C of equations 1-3: the largest attainable radius becomes exactly 1.
/// eps <= gamma * C * exp(-1/max_range) / (1 + exp(-tan(theta_max))) with theta_max the largest
/// half field of view, hence C = (1 + exp(-tan(theta_max))) * exp(1 / max_range) (inf for a
/// max_range below 1.41 mm; perspective_radii folds exp(1 / max_range) into each surfel's term).
double radius_normaliser(const RadiusParams& params);

/// @brief Perspective surfel radius (the paper's equations 1-3), one value per point.
///
/// `rays` are (m, 3) row-major vectors from the sensor origin to the surfels, `gamma` the
/// intensities already normalised to [0, 1] (empty: gamma = 1). Each ray uses the camera whose axis
/// is closest to it; theta is the angle to that axis and the depth is the projection on it.
/// Rays outside every camera's field of view (or of zero length) get eps = 1, i.e. confidence 0.
/// @throws std::invalid_argument on an empty camera list, a non-unit axis, a half_fov outside
///         (0, pi/2), or ranges that are not 0 < min_range < max_range.
std::vector<float> perspective_radii(const std::vector<double>& rays, const std::vector<float>& gamma,
                                     const RadiusParams& params, int num_threads);

/// The gamma rule, gamma = clamp(intensity / scale, 0, 1), given the largest finite intensity
/// (-inf or NaN: none): scale 1 when it is <= 1 (KITTI reflectance), 255 when <= 255 (8-bit
/// Velodyne reflectivity), else the largest intensity itself.
double intensity_scale_for(double max_intensity);

/// Density radius (the paper's LiDAR alternative): eps = min(1, spacing / (scale * voxel_size)).
std::vector<float> density_radii(const std::vector<float>& mean_spacing, double voxel_size,
                                 double scale);

}  // namespace surfelcore
