// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Binding of the network's exact float64 neighbourhoods (surfelcore.nn calls it on the
// encoder's and the correspondence head's point sets). Arrays are borrowed; the GIL is released
// around the search, so two clouds encoded on two Python threads search at once.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "arrays.hpp"
#include "surfelcore/nearest_k.hpp"

namespace surfelcore::bindings {

namespace {

using DoubleArray = py::array_t<double, py::array::c_style>;

void check_batch(const DoubleArray& a, const char* name) {
  if (a.ndim() != 3 || a.shape(2) != 3) {
    throw std::invalid_argument(std::string(name) + " must have shape (B, N, 3)");
  }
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
}

}  // namespace surfelcore::bindings
