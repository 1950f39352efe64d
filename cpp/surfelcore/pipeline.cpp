// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/pipeline.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "surfelcore/format.hpp"
#include "surfelcore/normals.hpp"
#include "surfelcore/sampling.hpp"
#include "surfelcore/voxel_grid.hpp"

namespace surfelcore {

namespace {

void validate(const SurfelParams& p) {
  if (p.k < 3) throw std::invalid_argument("k must be at least 3, got " + std::to_string(p.k));
  if (!p.sensor_origin.allFinite()) throw std::invalid_argument("sensor_origin must be finite");
  if (!(p.intensity_scale >= 0.0) || !std::isfinite(p.intensity_scale)) {
    throw std::invalid_argument("intensity_scale must be a positive finite number (0: auto)");
  }
}

/// Refuses voxel grid-local coordinates that overflowed float32. The input's non-finite rows are
/// skipped and the grid spans at most 2^21 voxels around its centre, so only a voxel_size beyond
/// about 1e32 m gets here; the neighbour search would have blamed the points, which are finite.
void check_local_finite(const Points3f& local, double voxel_size) {
  if (!std::all_of(local.begin(), local.end(), [](float v) { return std::isfinite(v); })) {
    throw std::invalid_argument("voxel_size (" + detail::format_g(voxel_size) +
                                " m) is too large: the voxel grid's local coordinates overflow "
                                "float32 (the neighbour search takes voxel_size up to 2e17 m)");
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

  check_local_finite(voxels.local, params.voxel_size);

  const Eigen::Vector3d sensor_local = params.sensor_origin - voxels.origin;
  NormalsResult normals = estimate_normals(voxels.local, params.k, sensor_local, nt);
  out.timings.index = normals.seconds_index;
  out.timings.knn_pca = normals.seconds_knn_pca;

  t = omp_get_wtime();
  const std::size_t m = voxels.size();
  const auto sm = static_cast<std::ptrdiff_t>(m);
  std::vector<float> radii;
  if (params.radius_mode == RadiusMode::Perspective) {
    const double scale = params.intensity_scale > 0.0 ? params.intensity_scale
                                                      : intensity_scale_for(voxels.max_intensity);
    std::vector<double> rays(3 * m);
    std::vector<float> gamma(voxels.intensity.empty() ? 0 : m);
    // Serial: a few microseconds of work; a parallel region would cost more (and, on a busy
    // machine, a whole time slice whenever the other thread is descheduled).
    for (std::ptrdiff_t si = 0; si < sm; ++si) {
      const auto i = static_cast<std::size_t>(si);
      for (std::size_t a = 0; a < 3; ++a) {
        rays[3 * i + a] =
            voxels.centroids[3 * i + a] - params.sensor_origin[static_cast<Eigen::Index>(a)];
      }
      if (!gamma.empty()) {
        gamma[i] = static_cast<float>(std::clamp(voxels.intensity[i] / scale, 0.0, 1.0));
      }
    }
    radii = perspective_radii(rays, gamma, params.radius, nt);
  } else {
    radii = density_radii(normals.mean_spacing, params.voxel_size, params.density_scale);
  }
  out.timings.radius = omp_get_wtime() - t;

  t = omp_get_wtime();
  if (params.num_surfels > 0 && params.num_surfels < m) {
    const std::vector<std::int64_t> keep =
        farthest_point_sampling(voxels.local, params.num_surfels, params.seed, nt);
    const std::size_t n_out = keep.size();
    out.positions.resize(3 * n_out);
    out.normals.resize(3 * n_out);
    out.radii.resize(n_out);
    out.valid.resize(n_out);
    if (!voxels.intensity.empty()) out.intensity.resize(n_out);
    for (std::size_t o = 0; o < n_out; ++o) {  // serial: copying is cheaper than a barrier
      const auto i = static_cast<std::size_t>(keep[o]);
      for (std::size_t a = 0; a < 3; ++a) {
        out.positions[3 * o + a] = static_cast<float>(voxels.centroids[3 * i + a]);
        out.normals[3 * o + a] = normals.normals[3 * i + a];
      }
      out.radii[o] = radii[i];
      out.valid[o] = normals.valid[i];
      if (!voxels.intensity.empty()) out.intensity[o] = voxels.intensity[i];
    }
  } else {
    // Every surfel, in voxel order: the per-surfel arrays move over as they are.
    out.positions.resize(3 * m);
    std::transform(voxels.centroids.begin(), voxels.centroids.end(), out.positions.begin(),
                   [](double c) { return static_cast<float>(c); });
    out.normals = std::move(normals.normals);
    out.radii = std::move(radii);
    out.valid = std::move(normals.valid);
    out.intensity = std::move(voxels.intensity);
  }
  // Free what is left of the intermediates while the clock runs: large frees cost page work.
  voxels = VoxelCloud{};
  normals = NormalsResult{};
  out.timings.sampling = omp_get_wtime() - t;
  return out;
}

template SurfelCloud make_surfels<float>(const PointsView<float>&, const ValuesView<float>&,
                                         const SurfelParams&);
template SurfelCloud make_surfels<double>(const PointsView<double>&, const ValuesView<double>&,
                                          const SurfelParams&);

}  // namespace surfelcore
