// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Zero-copy conversions between NumPy arrays and the core's views and vectors.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "surfelcore/types.hpp"

namespace surfelcore::bindings {

namespace py = pybind11;

/// Strided (n, >=3) view of a float32/float64 array; the Python layer has checked shape and dtype.
template <typename T>
PointsView<T> points_view(const py::array& a, const char* name) {
  if (a.ndim() != 2 || a.shape(1) < 3) {
    throw std::invalid_argument(std::string(name) + " must have shape (N, 3) or (N, 4)");
  }
  const auto item = static_cast<py::ssize_t>(sizeof(T));
  if (a.strides(0) % item != 0 || a.strides(1) % item != 0) {
    throw std::invalid_argument(std::string(name) + " has strides that are not whole elements");
  }
  return {static_cast<const T*>(a.data()), static_cast<std::size_t>(a.shape(0)),
          a.strides(0) / item, a.strides(1) / item};
}

template <typename T>
ValuesView<T> values_view(const py::object& o, std::size_t expected, const char* name) {
  if (o.is_none()) return {};
  const auto a = py::reinterpret_borrow<py::array>(o);
  if (a.ndim() != 1 || static_cast<std::size_t>(a.shape(0)) != expected) {
    throw std::invalid_argument(std::string(name) + " must have one value per point");
  }
  const auto item = static_cast<py::ssize_t>(sizeof(T));
  if (a.strides(0) % item != 0) {
    throw std::invalid_argument(std::string(name) + " has strides that are not whole elements");
  }
  return {static_cast<const T*>(a.data()), static_cast<std::size_t>(a.shape(0)), a.strides(0) / item};
}

/// Hands a vector's buffer to NumPy without copying: the array owns the moved vector.
template <typename T>
py::array_t<T> to_numpy(std::vector<T>&& v, std::vector<py::ssize_t> shape) {
  auto* owner = new std::vector<T>(std::move(v));
  py::capsule free_when_done(owner, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>(shape, owner->data(), free_when_done);
}

}  // namespace surfelcore::bindings
