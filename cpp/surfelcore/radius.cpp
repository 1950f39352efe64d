// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/radius.hpp"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace surfelcore {

namespace {
constexpr double kHalfPi = 1.5707963267948966;

void validate(const RadiusParams& params) {
  if (params.cameras.empty()) throw std::invalid_argument("cameras: at least one camera is needed");
  for (const auto& cam : params.cameras) {
    if (!cam.axis.allFinite() || std::abs(cam.axis.norm() - 1.0) > 1e-6) {
      throw std::invalid_argument("cameras: every axis must be a finite unit vector");
    }
    if (!(cam.half_fov > 0.0 && cam.half_fov < kHalfPi)) {
      throw std::invalid_argument("cameras: field of view must lie in (0, 180) degrees");
    }
  }
  if (!(params.min_range > 0.0 && params.min_range < params.max_range &&
        std::isfinite(params.max_range))) {
    throw std::invalid_argument("min_range/max_range: need 0 < min_range < max_range < inf");
  }
}

/// The angular factor of C, 1 + exp(-tan(theta_max)); C's range factor exp(1 / max_range) is
/// folded into each surfel's exp(-rho_hat) instead, since on its own it overflows once
/// max_range is below 1 / 709.78 m (and C * exp(-rho_hat) then read inf * 0 = NaN).
double angular_normaliser(const RadiusParams& params) {
  validate(params);
  double theta_max = 0.0;
  for (const auto& cam : params.cameras) theta_max = std::max(theta_max, cam.half_fov);
  return 1.0 + std::exp(-std::tan(theta_max));
}
}  // namespace

double radius_normaliser(const RadiusParams& params) {
  return angular_normaliser(params) * std::exp(1.0 / params.max_range);
}

std::vector<float> perspective_radii(const std::vector<double>& rays, const std::vector<float>& gamma,
                                     const RadiusParams& params, int num_threads) {
  const double c_angle = angular_normaliser(params);
  const std::size_t m = rays.size() / 3;
  if (!gamma.empty() && gamma.size() != m) throw std::invalid_argument("gamma: wrong length");
  const double rho_lo = 1.0 / params.max_range;
  const double rho_hi = 1.0 / params.min_range;
  std::vector<float> eps(m);
  // tan(theta) = |r x a| / (r . a) for a ray in front of the camera, so the cone test and the
  // formula need no atan2/tan per surfel (a third of this stage's time): theta <= half_fov is
  // tan(theta) <= tan(half_fov), both angles lying in [0, pi/2).
  std::vector<double> tan_half(params.cameras.size());
  for (std::size_t c = 0; c < tan_half.size(); ++c) {
    tan_half[c] = std::tan(params.cameras[c].half_fov);
  }
  const int nt = resolve_num_threads(num_threads);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (std::ptrdiff_t si = 0; si < static_cast<std::ptrdiff_t>(m); ++si) {
    const auto i = static_cast<std::size_t>(si);
    const Eigen::Vector3d r(rays[3 * i], rays[3 * i + 1], rays[3 * i + 2]);
    // The camera closest to the ray: the largest r . axis (|r| is common to all of them).
    std::size_t best = 0;
    double depth = r.dot(params.cameras[0].axis);
    for (std::size_t c = 1; c < params.cameras.size(); ++c) {
      const double d = r.dot(params.cameras[c].axis);
      if (d > depth) {
        depth = d;
        best = c;
      }
    }
    double value = 1.0;  // unseen by every camera (or a zero ray): no confidence
    if (depth > 0.0) {
      const double tan_theta = r.cross(params.cameras[best].axis).norm() / depth;
      if (tan_theta <= tan_half[best]) {
        const double rho_hat = std::clamp(1.0 / depth, rho_lo, rho_hi);
        const double g = gamma.empty() ? 1.0 : static_cast<double>(gamma[i]);
        // C * exp(-rho_hat) as exp(1 / max_range - rho_hat): never above 1, never NaN.
        value = g * c_angle * std::exp(rho_lo - rho_hat) / (1.0 + std::exp(-tan_theta));
      }
    }
    eps[i] = static_cast<float>(std::clamp(value, 0.0, 1.0));
  }
  return eps;
}

double intensity_scale_for(double max_intensity) {
  if (!(max_intensity > 1.0)) return 1.0;  // also none (-inf) and NaN
  if (max_intensity <= 255.0) return 255.0;
  return max_intensity;
}

std::vector<float> density_radii(const std::vector<float>& mean_spacing, double voxel_size,
                                 double scale) {
  if (!(scale > 0.0) || !std::isfinite(scale)) {
    throw std::invalid_argument("density_scale must be a positive finite number");
  }
  const double denom = scale * voxel_size;
  std::vector<float> eps(mean_spacing.size());
  for (std::size_t i = 0; i < eps.size(); ++i) {
    eps[i] = static_cast<float>(std::clamp(static_cast<double>(mean_spacing[i]) / denom, 0.0, 1.0));
  }
  return eps;
}

}  // namespace surfelcore
