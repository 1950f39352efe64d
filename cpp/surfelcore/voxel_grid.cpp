// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/voxel_grid.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace surfelcore {

int resolve_num_threads(int num_threads) {
  return num_threads > 0 ? num_threads : omp_get_max_threads();
}

namespace {

constexpr int kKeyBits = 21;
constexpr std::int64_t kMaxCells = std::int64_t{1} << kKeyBits;

template <typename T>
bool row_is_valid(const PointsView<T>& points, const ValuesView<T>& intensity, std::size_t i,
                  Eigen::Vector3d& p) {
  p = points(i);
  if (!p.allFinite()) return false;
  if (p.x() == 0.0 && p.y() == 0.0 && p.z() == 0.0) return false;  // no-return placeholder
  if (intensity.present() && !std::isfinite(intensity(i))) return false;
  return true;
}

}  // namespace

template <typename T>
VoxelCloud voxel_downsample(const PointsView<T>& points, const ValuesView<T>& intensity,
                            double voxel_size, int num_threads) {
  if (!(voxel_size > 0.0) || !std::isfinite(voxel_size)) {
    throw std::invalid_argument("voxel_size must be a positive finite number");
  }
  const int nt = resolve_num_threads(num_threads);
  const std::size_t n = points.size;
  const double inv = 1.0 / voxel_size;

  // Pass 1: integer cell of every valid row and the grid's bounding box.
  constexpr std::int64_t kInvalid = std::numeric_limits<std::int64_t>::min();
  std::vector<std::int64_t> cells(3 * n);
  std::int64_t lo[3] = {std::numeric_limits<std::int64_t>::max(),
                        std::numeric_limits<std::int64_t>::max(),
                        std::numeric_limits<std::int64_t>::max()};
  std::int64_t hi[3] = {std::numeric_limits<std::int64_t>::min(),
                        std::numeric_limits<std::int64_t>::min(),
                        std::numeric_limits<std::int64_t>::min()};
  std::size_t num_valid = 0;
#pragma omp parallel num_threads(nt)
  {
    std::int64_t tlo[3] = {lo[0], lo[1], lo[2]};
    std::int64_t thi[3] = {hi[0], hi[1], hi[2]};
    std::size_t tvalid = 0;
#pragma omp for schedule(static)
    for (std::ptrdiff_t si = 0; si < static_cast<std::ptrdiff_t>(n); ++si) {
      const auto i = static_cast<std::size_t>(si);
      Eigen::Vector3d p;
      bool ok = row_is_valid(points, intensity, i, p);
      for (int a = 0; ok && a < 3; ++a) {
        const double c = std::floor(p[a] * inv);
        if (!(std::abs(c) < 4e18)) ok = false;  // would overflow int64: treat as invalid row
      }
      if (!ok) {
        cells[3 * i] = kInvalid;
        continue;
      }
      ++tvalid;
      for (int a = 0; a < 3; ++a) {
        const auto c = static_cast<std::int64_t>(std::floor(p[a] * inv));
        cells[3 * i + static_cast<std::size_t>(a)] = c;
        tlo[a] = std::min(tlo[a], c);
        thi[a] = std::max(thi[a], c);
      }
    }
#pragma omp critical
    {
      num_valid += tvalid;
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], tlo[a]);
        hi[a] = std::max(hi[a], thi[a]);
      }
    }
  }
  if (num_valid == 0) {
    throw std::invalid_argument("points: no valid point (all rows are NaN/Inf or (0, 0, 0))");
  }
  for (int a = 0; a < 3; ++a) {
    if (hi[a] - lo[a] >= kMaxCells) {
      throw std::invalid_argument(
          "voxel_size is too small for the extent of points: the grid would need more than 2^21 "
          "voxels along an axis (extent " +
          std::to_string(static_cast<double>(hi[a] - lo[a]) * voxel_size) + " m)");
    }
  }

  // Pass 2: 63-bit voxel keys, sorted together with the row index so ties keep input order.
  std::vector<std::pair<std::uint64_t, std::uint32_t>> order;
  order.reserve(num_valid);
  for (std::size_t i = 0; i < n; ++i) {
    if (cells[3 * i] == kInvalid) continue;
    const auto x = static_cast<std::uint64_t>(cells[3 * i] - lo[0]);
    const auto y = static_cast<std::uint64_t>(cells[3 * i + 1] - lo[1]);
    const auto z = static_cast<std::uint64_t>(cells[3 * i + 2] - lo[2]);
    order.emplace_back((z << (2 * kKeyBits)) | (y << kKeyBits) | x, static_cast<std::uint32_t>(i));
  }
  std::sort(order.begin(), order.end());

  // Segment boundaries: voxel v holds order[starts[v] .. starts[v + 1]).
  std::vector<std::size_t> starts;
  starts.reserve(order.size() / 4 + 1);
  for (std::size_t j = 0; j < order.size(); ++j) {
    if (j == 0 || order[j].first != order[j - 1].first) starts.push_back(j);
  }
  const std::size_t m = starts.size();
  starts.push_back(order.size());

  VoxelCloud out;
  out.num_skipped = n - num_valid;
  out.centroids.resize(3 * m);
  out.local.resize(3 * m);
  out.counts.resize(m);
  if (intensity.present()) out.intensity.resize(m);
  // Origin: centre of the occupied grid, so local coordinates stay small.
  for (int a = 0; a < 3; ++a) {
    out.origin[a] = 0.5 * static_cast<double>(lo[a] + hi[a] + 1) * voxel_size;
  }

#pragma omp parallel for num_threads(nt) schedule(static)
  for (std::ptrdiff_t sv = 0; sv < static_cast<std::ptrdiff_t>(m); ++sv) {
    const auto v = static_cast<std::size_t>(sv);
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    double isum = 0.0;
    for (std::size_t j = starts[v]; j < starts[v + 1]; ++j) {
      const std::size_t i = order[j].second;
      sum += points(i);
      if (intensity.present()) isum += intensity(i);
    }
    const auto count = static_cast<double>(starts[v + 1] - starts[v]);
    const Eigen::Vector3d c = sum / count;
    for (int a = 0; a < 3; ++a) {
      out.centroids[3 * v + static_cast<std::size_t>(a)] = c[a];
      out.local[3 * v + static_cast<std::size_t>(a)] = static_cast<float>(c[a] - out.origin[a]);
    }
    out.counts[v] = static_cast<std::uint32_t>(starts[v + 1] - starts[v]);
    if (intensity.present()) out.intensity[v] = static_cast<float>(isum / count);
  }
  return out;
}

template VoxelCloud voxel_downsample<float>(const PointsView<float>&, const ValuesView<float>&,
                                            double, int);
template VoxelCloud voxel_downsample<double>(const PointsView<double>&,
                                             const ValuesView<double>&, double, int);

}  // namespace surfelcore
