// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace surfelcore {

/// Read-only strided view of an (n, 3) block of coordinates, for example a column slice of a
/// NumPy array. Strides are in elements, so no copy is needed for any row-major layout.
template <typename T>
struct PointsView {
  const T* data = nullptr;
  std::size_t size = 0;
  std::ptrdiff_t row_stride = 3;
  std::ptrdiff_t col_stride = 1;

  Eigen::Vector3d operator()(std::size_t i) const {
    const T* row = data + static_cast<std::ptrdiff_t>(i) * row_stride;
    return {static_cast<double>(row[0]), static_cast<double>(row[col_stride]),
            static_cast<double>(row[2 * col_stride])};
  }
};

/// Read-only strided view of n scalars (an intensity column); `data == nullptr` means "absent".
template <typename T>
struct ValuesView {
  const T* data = nullptr;
  std::size_t size = 0;
  std::ptrdiff_t stride = 1;

  bool present() const { return data != nullptr; }
  double operator()(std::size_t i) const {
    return static_cast<double>(data[static_cast<std::ptrdiff_t>(i) * stride]);
  }
};

/// Row-major (n, 3) float32 block, the layout every stage after downsampling works on.
using Points3f = std::vector<float>;

/// Fixed part of the thread cap (see max_threads): any value up to it works on every machine.
constexpr int kMaxThreads = 256;

/// The largest num_threads accepted: max(kMaxThreads, omp_get_num_procs()). Results never depend
/// on the thread count and threads beyond the cores only cost, while a huge team kills the
/// process inside libgomp (segfault, or exit(1) when thread creation fails under a memory cap).
/// The fixed floor keeps a script that works on one machine working on a smaller one.
int max_threads();

/// 0 (or negative) means "all cores" (OMP_NUM_THREADS, capped by max_threads()); 1..max_threads()
/// are used as given. Defined in threads.cpp.
/// @throws std::invalid_argument naming num_threads when it exceeds max_threads().
int resolve_num_threads(int num_threads);

}  // namespace surfelcore
