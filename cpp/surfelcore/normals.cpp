// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/normals.hpp"

#include <flann/flann.hpp>
#include <omp.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace surfelcore {

namespace {
using FlannIndex = flann::Index<flann::L2_Simple<float>>;
constexpr int kLeafSize = 12;
constexpr double kCollinearRatio = 1e-6;
}  // namespace

struct KnnIndex::Impl {
  flann::Matrix<float> data;
  FlannIndex index;
  Impl(const float* points, std::size_t size)
      : data(const_cast<float*>(points), size, 3), index(data, flann::KDTreeSingleIndexParams(kLeafSize)) {
    index.buildIndex();
  }
};

KnnIndex::KnnIndex(const float* points, std::size_t size) : impl_(nullptr), size_(size) {
  if (size == 0) throw std::invalid_argument("points: cannot build a neighbour index on 0 points");
  impl_ = new Impl(points, size);
}

KnnIndex::~KnnIndex() { delete impl_; }

void KnnIndex::search(const float* queries, std::size_t num_queries, int k,
                      std::int64_t* indices, float* sq_dists, int num_threads) const {
  if (k < 1 || static_cast<std::size_t>(k) > size_) {
    throw std::invalid_argument("k must be between 1 and the number of points");
  }
  const int nt = resolve_num_threads(num_threads);
  flann::SearchParams params(flann::FLANN_CHECKS_UNLIMITED, 0.0f, true);
  params.cores = 1;  // we parallelise over query blocks ourselves (deterministic, no nested pools)
  constexpr std::ptrdiff_t kBlock = 256;
  const auto nq = static_cast<std::ptrdiff_t>(num_queries);
  const std::ptrdiff_t num_blocks = (nq + kBlock - 1) / kBlock;
#pragma omp parallel num_threads(nt)
  {
    std::vector<std::size_t> idx(static_cast<std::size_t>(kBlock * k));
    std::vector<float> dst(static_cast<std::size_t>(kBlock * k));
#pragma omp for schedule(dynamic, 4)
    for (std::ptrdiff_t b = 0; b < num_blocks; ++b) {
      const std::ptrdiff_t begin = b * kBlock;
      const auto count = static_cast<std::size_t>(std::min(kBlock, nq - begin));
      flann::Matrix<float> q(const_cast<float*>(queries + 3 * begin), count, 3);
      flann::Matrix<std::size_t> mi(idx.data(), count, static_cast<std::size_t>(k));
      flann::Matrix<float> md(dst.data(), count, static_cast<std::size_t>(k));
      impl_->index.knnSearch(q, mi, md, static_cast<std::size_t>(k), params);
      for (std::size_t j = 0; j < count * static_cast<std::size_t>(k); ++j) {
        indices[begin * k + static_cast<std::ptrdiff_t>(j)] = static_cast<std::int64_t>(idx[j]);
        sq_dists[begin * k + static_cast<std::ptrdiff_t>(j)] = dst[j];
      }
    }
  }
}

NormalsResult estimate_normals(const Points3f& points, int k, const Eigen::Vector3d& sensor,
                               int num_threads) {
  const std::size_t m = points.size() / 3;
  if (k < 1) throw std::invalid_argument("k must be at least 1");
  const int kk = static_cast<int>(std::min<std::size_t>(static_cast<std::size_t>(k), m));
  const int nt = resolve_num_threads(num_threads);

  NormalsResult out;
  out.normals.resize(3 * m);
  out.valid.resize(m);
  out.mean_spacing.resize(m);

  const double t0 = omp_get_wtime();
  KnnIndex index(points.data(), m);
  const double t1 = omp_get_wtime();

  // Fused KNN + PCA over blocks of queries: the neighbour lists never leave the cache.
  constexpr std::ptrdiff_t kBlock = 256;
  const auto nm = static_cast<std::ptrdiff_t>(m);
  const std::ptrdiff_t num_blocks = (nm + kBlock - 1) / kBlock;
  const auto ku = static_cast<std::size_t>(kk);
#pragma omp parallel num_threads(nt)
  {
    std::vector<std::int64_t> idx(static_cast<std::size_t>(kBlock) * ku);
    std::vector<float> dst(static_cast<std::size_t>(kBlock) * ku);
#pragma omp for schedule(dynamic, 4)
    for (std::ptrdiff_t b = 0; b < num_blocks; ++b) {
      const std::ptrdiff_t begin = b * kBlock;
      const auto count = static_cast<std::size_t>(std::min(kBlock, nm - begin));
      index.search(points.data() + 3 * begin, count, kk, idx.data(), dst.data(), 1);
      for (std::size_t q = 0; q < count; ++q) {
        const std::size_t i = static_cast<std::size_t>(begin) + q;
        const std::int64_t* nb = idx.data() + q * ku;
        const float* nd = dst.data() + q * ku;
        // Covariance in double around the neighbourhood mean.
        Eigen::Vector3d mean = Eigen::Vector3d::Zero();
        for (std::size_t j = 0; j < ku; ++j) {
          const float* p = points.data() + 3 * nb[j];
          mean += Eigen::Vector3d(p[0], p[1], p[2]);
        }
        mean /= static_cast<double>(ku);
        Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
        double spacing = 0.0;
        for (std::size_t j = 0; j < ku; ++j) {
          const float* p = points.data() + 3 * nb[j];
          const Eigen::Vector3d d = Eigen::Vector3d(p[0], p[1], p[2]) - mean;
          cov.noalias() += d * d.transpose();
          spacing += std::sqrt(static_cast<double>(nd[j]));
        }
        out.mean_spacing[i] = ku > 1 ? static_cast<float>(spacing / static_cast<double>(ku - 1)) : 0.0f;

        const float* pi = points.data() + 3 * i;
        const Eigen::Vector3d to_sensor = sensor - Eigen::Vector3d(pi[0], pi[1], pi[2]);
        Eigen::Vector3d normal;
        bool valid = false;
        if (ku >= 3) {
          Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
          es.computeDirect(cov);
          const Eigen::Vector3d ev = es.eigenvalues();  // ascending
          if (ev[2] > 0.0 && ev[1] > kCollinearRatio * ev[2] && es.info() == Eigen::Success) {
            normal = es.eigenvectors().col(0);
            const double len = normal.norm();
            valid = std::isfinite(len) && len > 0.5;
            if (valid) normal /= len;
          }
        }
        if (valid) {
          if (normal.dot(to_sensor) < 0.0) normal = -normal;
        } else {
          const double len = to_sensor.norm();
          normal = len > 0.0 ? Eigen::Vector3d(to_sensor / len) : Eigen::Vector3d::UnitZ();
        }
        for (int a = 0; a < 3; ++a) out.normals[3 * i + static_cast<std::size_t>(a)] = static_cast<float>(normal[a]);
        out.valid[i] = valid ? 1 : 0;
      }
    }
  }
  out.seconds_index = t1 - t0;
  out.seconds_knn_pca = omp_get_wtime() - t1;
  return out;
}

}  // namespace surfelcore
