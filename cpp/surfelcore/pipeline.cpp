// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/pipeline.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "surfelcore/normals.hpp"
#include "surfelcore/sampling.hpp"
#include "surfelcore/voxel_grid.hpp"

namespace surfelcore {

namespace {

void validate(const SurfelParams& p) {
  if (p.k < 3) throw std::invalid_argument("k must be at least 3, got " + std::to_string(p.k));
  if (!p.sensor_origin.allFinite()) throw std::invalid_argument("sensor_origin must be finite");
  if (!(p.intensity_scale > 0.0) || !std::isfinite(p.intensity_scale)) {
    throw std::invalid_argument("intensity_scale must be a positive finite number");
  }
}

}  // namespace

template <typename T>
SurfelCloud make_surfels(const PointsView<T>& points, const ValuesView<T>& intensity,
                         const SurfelParams& params) {
  validate(params);
  if (params.radius_mode == RadiusMode::Perspective) {
    radius_normaliser(params.radius);  // validates the cameras and ranges before any work
  }
  const int nt = resolve_num_threads(params.num_threads);
  SurfelCloud out;
  out.num_input = points.size;

  double t = omp_get_wtime();
  VoxelCloud voxels = voxel_downsample(points, intensity, params.voxel_size, nt);
  out.timings.downsample = omp_get_wtime() - t;
  out.num_skipped = voxels.num_skipped;
  out.num_voxels = voxels.size();
  const std::size_t num_valid = points.size - voxels.num_skipped;
  if (static_cast<std::size_t>(params.k) > num_valid) {
    throw std::invalid_argument("k (" + std::to_string(params.k) +
                                ") is larger than the number of valid points (" +
                                std::to_string(num_valid) + ")");
  }

  const Eigen::Vector3d sensor_local = params.sensor_origin - voxels.origin;
  NormalsResult normals = estimate_normals(voxels.local, params.k, sensor_local, nt);
  out.timings.index = normals.seconds_index;
  out.timings.knn_pca = normals.seconds_knn_pca;

  t = omp_get_wtime();
  const std::size_t m = voxels.size();
  std::vector<float> radii;
  if (params.radius_mode == RadiusMode::Perspective) {
    std::vector<double> rays(3 * m);
    for (std::size_t i = 0; i < 3 * m; ++i) rays[i] = voxels.centroids[i] - params.sensor_origin[static_cast<Eigen::Index>(i % 3)];
    std::vector<float> gamma;
    if (!voxels.intensity.empty()) {
      gamma.resize(m);
      for (std::size_t i = 0; i < m; ++i) {
        gamma[i] = static_cast<float>(std::clamp(voxels.intensity[i] / params.intensity_scale, 0.0, 1.0));
      }
    }
    radii = perspective_radii(rays, gamma, params.radius, nt);
  } else {
    radii = density_radii(normals.mean_spacing, params.voxel_size, params.density_scale);
  }
  out.timings.radius = omp_get_wtime() - t;

  t = omp_get_wtime();
  std::vector<std::int64_t> keep;
  if (params.num_surfels > 0 && params.num_surfels < m) {
    keep = farthest_point_sampling(voxels.local, params.num_surfels, params.seed, nt);
  } else {
    keep.resize(m);
    for (std::size_t i = 0; i < m; ++i) keep[i] = static_cast<std::int64_t>(i);
  }
  const std::size_t n_out = keep.size();
  out.positions.resize(3 * n_out);
  out.normals.resize(3 * n_out);
  out.radii.resize(n_out);
  out.valid.resize(n_out);
  if (!voxels.intensity.empty()) out.intensity.resize(n_out);
  for (std::size_t o = 0; o < n_out; ++o) {
    const auto i = static_cast<std::size_t>(keep[o]);
    for (std::size_t a = 0; a < 3; ++a) {
      out.positions[3 * o + a] = static_cast<float>(voxels.centroids[3 * i + a]);
      out.normals[3 * o + a] = normals.normals[3 * i + a];
    }
    out.radii[o] = radii[i];
    out.valid[o] = normals.valid[i];
    if (!voxels.intensity.empty()) out.intensity[o] = voxels.intensity[i];
  }
  out.timings.sampling = omp_get_wtime() - t;
  return out;
}

template SurfelCloud make_surfels<float>(const PointsView<float>&, const ValuesView<float>&,
                                         const SurfelParams&);
template SurfelCloud make_surfels<double>(const PointsView<double>&, const ValuesView<double>&,
                                          const SurfelParams&);

}  // namespace surfelcore
