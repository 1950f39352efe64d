// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Bindings of the network's kernels: the exact float64 neighbourhoods (surfelcore.nn calls it on
// the encoder's and the correspondence head's point sets), and the neighbour aggregation and
// orbit sums of the anchor convolutions (inference). Arrays are borrowed; the GIL is released
// around the work, so two clouds encoded on two Python threads run at once.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "arrays.hpp"
#include "surfelcore/anchor_conv.hpp"
#include "surfelcore/interpolation.hpp"
#include "surfelcore/matching.hpp"
#include "surfelcore/nearest_k.hpp"

namespace surfelcore::bindings {

namespace {

using DoubleArray = py::array_t<double, py::array::c_style>;

/// num_threads of a network kernel: the caller always chooses (at least 1), and the core's cap
/// applies as in every other stage (a team of 10**6 segfaulted inside libgomp).
int kernel_threads(int num_threads) {
  if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
  return resolve_num_threads(num_threads);
}

void check_batch(const DoubleArray& a, const char* name) {
  if (a.ndim() != 3 || a.shape(2) != 3) {
    throw std::invalid_argument(std::string(name) + " must have shape (B, N, 3)");
  }
}

/// The width of one row of `features` (the product of its axes after the first), each of those
/// axes appended to `shape`: the output of a kernel that maps rows to rows keeps them.
template <typename T>
std::size_t append_row_axes(const py::array_t<T, py::array::c_style>& features,
                            std::vector<py::ssize_t>& shape) {
  std::size_t width = 1;
  for (py::ssize_t d = 1; d < features.ndim(); ++d) {
    width *= static_cast<std::size_t>(features.shape(d));
    shape.push_back(features.shape(d));
  }
  return width;
}

/// A new array of `shape`, or the caller's `out` (reused between calls: fresh pages cost as much
/// as the work here) when it is an array of T; the caller checks its layout.
template <typename T>
py::array_t<T> output_array(const py::object& out, const std::vector<py::ssize_t>& shape,
                            const char* whose) {
  if (out.is_none()) return py::array_t<T>(shape);
  if (!py::isinstance<py::array_t<T>>(out)) {
    throw std::invalid_argument(std::string("out must be an array of ") + whose + " dtype");
  }
  return py::reinterpret_borrow<py::array_t<T>>(out);
}

/// bins (P, R, O, C) of grouped (P, K, C, A) under table (R, K, A): see anchor_conv.hpp.
template <typename T>
py::array_t<T> orbit_bins_of(const py::array_t<T>& grouped,
                             const py::array_t<std::int64_t, py::array::c_style>& table,
                             std::size_t orbits, int num_threads, py::object out) {
  if (grouped.ndim() != 4) throw std::invalid_argument("grouped must have shape (P, K, C, A)");
  if (table.ndim() != 3) throw std::invalid_argument("table must have shape (R, K, A)");
  if (table.shape(1) != grouped.shape(1) || table.shape(2) != grouped.shape(3)) {
    throw std::invalid_argument("table's (K, A) must match grouped's kernel and anchor axes");
  }
  if (orbits < 1) throw std::invalid_argument("orbits must be at least 1");
  num_threads = kernel_threads(num_threads);
  // Each row's (K, C, A) block contiguous, or its (K, A, C) block seen through a transpose of
  // the last two axes (channels last: the core's aggregation writes that layout); rows may lie
  // further apart (a slice of a wider aggregation), never closer.
  const auto item = static_cast<py::ssize_t>(sizeof(T));
  const py::ssize_t nc = grouped.shape(2), na = grouped.shape(3);
  const py::ssize_t block = grouped.shape(1) * nc * na;
  const bool kernel_ok = grouped.strides(1) == item * nc * na;
  const bool standard = grouped.strides(3) == item && grouped.strides(2) == item * na;
  const bool channels_last =
      !standard && grouped.strides(2) == item && grouped.strides(3) == item * nc;
  const bool rows_ok = grouped.shape(0) <= 1 ||
                       (grouped.strides(0) % item == 0 && grouped.strides(0) / item >= block);
  if (!kernel_ok || !(standard || channels_last) || !rows_ok) {
    throw std::invalid_argument(
        "grouped must be C-contiguous within each row, or its last two axes a transpose of a "
        "C-contiguous row (a row slice is fine)");
  }
  const auto row_stride =
      static_cast<std::size_t>(grouped.shape(0) <= 1 ? block : grouped.strides(0) / item);
  const auto p = static_cast<std::size_t>(grouped.shape(0));
  const auto r = static_cast<std::size_t>(table.shape(0));
  const auto c = static_cast<std::size_t>(grouped.shape(2));
  const std::vector<py::ssize_t> shape{static_cast<py::ssize_t>(p), static_cast<py::ssize_t>(r),
                                       static_cast<py::ssize_t>(orbits),
                                       static_cast<py::ssize_t>(c)};
  py::array_t<T> bins = output_array<T>(out, shape, "grouped's");
  if (!out.is_none()) {
    const bool contiguous = (bins.flags() & py::array::c_style) != 0;
    if (!contiguous || !bins.writeable() || bins.ndim() != 4 ||
        !std::equal(shape.begin(), shape.end(), bins.shape())) {
      throw std::invalid_argument("out must be a writeable C-contiguous (P, R, O, C) array");
    }
  }
  {
    py::gil_scoped_release release;
    orbit_bins(grouped.data(), p, row_stride, static_cast<std::size_t>(grouped.shape(1)), c,
               static_cast<std::size_t>(na), channels_last, table.data(), r, orbits,
               bins.mutable_data(), num_threads);
  }
  return bins;
}

/// out (M, K, *inner) of features (R, *inner), index (M, k), weights (M, K, k): see
/// anchor_conv.hpp.
template <typename T>
py::array_t<T> aggregate_of(const py::array_t<T, py::array::c_style>& features,
                            const py::array_t<std::int64_t, py::array::c_style>& index,
                            const py::array_t<T, py::array::c_style>& weights, int num_threads) {
  if (features.ndim() < 1) throw std::invalid_argument("features must have a row axis");
  if (index.ndim() != 2) throw std::invalid_argument("index must have shape (M, k)");
  if (weights.ndim() != 3 || weights.shape(0) != index.shape(0) ||
      weights.shape(2) != index.shape(1)) {
    throw std::invalid_argument("weights must have shape (M, K, k) for index (M, k)");
  }
  num_threads = kernel_threads(num_threads);
  std::vector<py::ssize_t> shape{index.shape(0), weights.shape(1)};
  const std::size_t width = append_row_axes(features, shape);
  py::array_t<T> out(shape);
  {
    py::gil_scoped_release release;
    aggregate_neighbours(features.data(), static_cast<std::size_t>(features.shape(0)), width,
                         index.data(), weights.data(), static_cast<std::size_t>(index.shape(0)),
                         static_cast<std::size_t>(index.shape(1)),
                         static_cast<std::size_t>(weights.shape(1)), out.mutable_data(),
                         num_threads);
  }
  return out;
}

/// out (M, *inner) of features (R, *inner), index (M, k), weights (M, k): see interpolation.hpp.
/// A given out is (M, S, C) for features (R, S, C), its last axis contiguous (a slice of a wider
/// array along it is fine).
template <typename T>
py::array_t<T> interpolate_of(const py::array_t<T, py::array::c_style>& features,
                              const py::array_t<std::int64_t, py::array::c_style>& index,
                              const py::array_t<T, py::array::c_style>& weights, int num_threads,
                              py::object out) {
  if (features.ndim() < 1) throw std::invalid_argument("features must have a row axis");
  if (index.ndim() != 2 || index.shape(1) < 1) {
    throw std::invalid_argument("index must have shape (M, k) with k >= 1");
  }
  if (weights.ndim() != 2 || weights.shape(0) != index.shape(0) ||
      weights.shape(1) != index.shape(1)) {
    throw std::invalid_argument("weights must have index's shape (M, k)");
  }
  num_threads = kernel_threads(num_threads);
  std::vector<py::ssize_t> shape{index.shape(0)};
  const std::size_t width = append_row_axes(features, shape);
  const auto item = static_cast<py::ssize_t>(sizeof(T));
  std::size_t segments = 1, length = width, row_stride = width, segment_stride = width;
  py::array_t<T> result = output_array<T>(out, shape, "features'");
  if (!out.is_none()) {
    const bool fits = features.ndim() == 3 && result.ndim() == 3 &&
                      std::equal(shape.begin(), shape.end(), result.shape());
    if (!fits || !result.writeable() || result.strides(2) != item ||
        result.strides(1) % item != 0 || result.strides(0) % item != 0 ||
        result.strides(1) < item * result.shape(2) ||
        result.strides(0) < result.strides(1) * result.shape(1)) {
      throw std::invalid_argument(
          "out must be a writeable (M, S, C) array for features (R, S, C), its last axis "
          "contiguous and its rows apart");
    }
    segments = static_cast<std::size_t>(features.shape(1));
    length = static_cast<std::size_t>(features.shape(2));
    row_stride = static_cast<std::size_t>(result.strides(0) / item);
    segment_stride = static_cast<std::size_t>(result.strides(1) / item);
  }
  {
    py::gil_scoped_release release;
    interpolate_rows(features.data(), static_cast<std::size_t>(features.shape(0)), segments, length,
                     index.data(), weights.data(), static_cast<std::size_t>(index.shape(0)),
                     static_cast<std::size_t>(index.shape(1)), result.mutable_data(), row_stride,
                     segment_stride, num_threads);
  }
  return result;
}

/// (row_lse (B, M), col_lse (B, N), best_col (B, M), best_row (B, N)) of scores (B, M, N): see
/// matching.hpp, once per batch item.
template <typename T>
py::tuple dual_softmax_of(const py::array_t<T, py::array::c_style>& scores, int num_threads) {
  if (scores.ndim() != 3 || scores.shape(1) < 1 || scores.shape(2) < 1) {
    throw std::invalid_argument("scores must have shape (B, M, N) with M, N >= 1");
  }
  num_threads = kernel_threads(num_threads);
  const py::ssize_t b = scores.shape(0), rows = scores.shape(1), cols = scores.shape(2);
  py::array_t<T> row_lse({b, rows}), col_lse({b, cols});
  py::array_t<std::int64_t> best_col({b, rows}), best_row({b, cols});
  {
    py::gil_scoped_release release;
    for (py::ssize_t i = 0; i < b; ++i) {
      dual_softmax_maxima(scores.data() + i * rows * cols, static_cast<std::size_t>(rows),
                          static_cast<std::size_t>(cols), row_lse.mutable_data() + i * rows,
                          col_lse.mutable_data() + i * cols, best_col.mutable_data() + i * rows,
                          best_row.mutable_data() + i * cols, num_threads);
    }
  }
  return py::make_tuple(row_lse, col_lse, best_col, best_row);
}

}  // namespace

void define_network(py::module_& m) {
  m.def(
      "nearest_k",
      [](const DoubleArray& points, const DoubleArray& queries, std::size_t k, double radius,
         int num_threads) {
        check_batch(points, "points");
        check_batch(queries, "queries");
        if (points.shape(0) != queries.shape(0)) {
          throw std::invalid_argument("points and queries must have the same batch size");
        }
        const auto b = static_cast<std::size_t>(points.shape(0));
        const auto n = static_cast<std::size_t>(points.shape(1));
        const auto q = static_cast<std::size_t>(queries.shape(1));
        if (k < 1 || k > n) {
          throw std::invalid_argument("k must be in [1, " + std::to_string(n) + "], got " +
                                      std::to_string(k));
        }
        if (!(radius > 0)) throw std::invalid_argument("radius must be positive (inf: no ball)");
        num_threads = kernel_threads(num_threads);
        const double max_distance2 = radius * radius;
        std::vector<std::int64_t> index(b * q * k);
        std::vector<double> distance2(index.size());
        {
          py::gil_scoped_release release;
          for (std::size_t i = 0; i < b; ++i) {
            nearest_k(points.data() + 3 * n * i, n, queries.data() + 3 * q * i, q, k, max_distance2,
                      index.data() + q * k * i, distance2.data() + q * k * i, num_threads);
          }
        }
        const std::vector<py::ssize_t> shape{
            static_cast<py::ssize_t>(b), static_cast<py::ssize_t>(q), static_cast<py::ssize_t>(k)};
        return py::make_tuple(to_numpy(std::move(index), shape),
                              to_numpy(std::move(distance2), shape));
      },
      py::arg("points"), py::arg("queries"), py::arg("k"), py::arg("radius"),
      py::arg("num_threads"),
      "Exact k nearest rows of points (B, N, 3) within radius (inf: any) of each of queries "
      "(B, M, 3), float64, ordered by (squared distance, index): (index (B, M, k) int64, squared "
      "distance (B, M, k)); unfilled slots hold index 0 and distance inf.");

  const char* aggregate_doc =
      "Neighbour features summed onto kernel points: out[m, k] = sum over j of weights[m, k, j] "
      "* features[index[m, j]] (features (R, ...), index (M, n) int64 in [0, R), weights (M, K, "
      "n); out (M, K, ...)), neighbours added in order.";
  m.def("aggregate_neighbours", &aggregate_of<float>, py::arg("features"), py::arg("index"),
        py::arg("weights"), py::arg("num_threads"), aggregate_doc);
  m.def("aggregate_neighbours", &aggregate_of<double>, py::arg("features"), py::arg("index"),
        py::arg("weights"), py::arg("num_threads"), aggregate_doc);

  const char* interpolate_doc =
      "Weighted sums of indexed rows: out[m] = sum over j of weights[m, j] * "
      "features[index[m, j]] (features (R, ...), index (M, k) int64 in [0, R), weights (M, k); "
      "out (M, ...)), each product rounded before its add, in order: bitwise torch's "
      "(weights[..., None] * features[index]).sum(1). out: an optional (M, S, C) array to write "
      "into for features (R, S, C), its last axis contiguous (e.g. a slice of a wider array).";
  m.def("interpolate_rows", &interpolate_of<float>, py::arg("features"), py::arg("index"),
        py::arg("weights"), py::arg("num_threads"), py::arg("out") = py::none(), interpolate_doc);
  m.def("interpolate_rows", &interpolate_of<double>, py::arg("features"), py::arg("index"),
        py::arg("weights"), py::arg("num_threads"), py::arg("out") = py::none(), interpolate_doc);

  const char* orbit_doc =
      "Orbit sums of an anchor convolution's input: bins (P, R, O, C) with bins[p, r, o, c] the "
      "sum of grouped[p, k, c, a] (grouped (P, K, C, A), each row's block C-contiguous or the "
      "transpose of a C-contiguous (K, A, C) block, which is read in place) over the "
      "(k, a) with table[r, k, a] == o (table (R, K, A) int64, values in [0, orbits)); members "
      "added in (k, a) order. out: an optional C-contiguous buffer of that shape and grouped's "
      "dtype to write into (reused between calls).";
  const char* dual_softmax_doc =
      "The dual softmax P = softmax(S, rows) * softmax(S, columns) of scores S (B, M, N) in the "
      "log domain, log P = 2 S - row_lse[:, :, None] - col_lse[:, None, :]: (row_lse (B, M), "
      "col_lse (B, N), best_col (B, M) = argmax_j P, best_row (B, N) = argmax_i P; int64, the "
      "first index on ties). The same values for any num_threads.";
  m.def("dual_softmax_maxima", &dual_softmax_of<float>, py::arg("scores"), py::arg("num_threads"),
        dual_softmax_doc);
  m.def("dual_softmax_maxima", &dual_softmax_of<double>, py::arg("scores"), py::arg("num_threads"),
        dual_softmax_doc);

  m.def("orbit_bins", &orbit_bins_of<float>, py::arg("grouped"), py::arg("table"),
        py::arg("orbits"), py::arg("num_threads"), py::arg("out") = py::none(), orbit_doc);
  m.def("orbit_bins", &orbit_bins_of<double>, py::arg("grouped"), py::arg("table"),
        py::arg("orbits"), py::arg("num_threads"), py::arg("out") = py::none(), orbit_doc);
}

}  // namespace surfelcore::bindings
