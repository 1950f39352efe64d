// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Bindings of the preprocessing stages. Inputs are borrowed as strided views (no copy), outputs
// are vectors moved into NumPy arrays (no copy), and the GIL is released around the C++ work.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>

#include "arrays.hpp"
#include "surfelcore/normals.hpp"
#include "surfelcore/pipeline.hpp"
#include "surfelcore/sampling.hpp"
#include "surfelcore/voxel_grid.hpp"

namespace surfelcore::bindings {

namespace {

/// Whether dt is a native-endian IEEE float of `size` bytes. By kind and size, not identity: an
/// array that went through pickle (or astype('=f4')) has an equal dtype that is another object.
bool is_native_float(const py::dtype& dt, py::ssize_t size) {
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
  constexpr char kSwapped = '<';
#else
  constexpr char kSwapped = '>';
#endif
  return dt.kind() == 'f' && dt.itemsize() == size && dt.byteorder() != kSwapped;
}

std::string dtype_name(const py::dtype& dt) { return py::str(dt).cast<std::string>(); }

/// Calls f(PointsView<T>, ValuesView<T>) with T = float or double, per the points' dtype. The
/// Python layer (_validation.points_and_intensity) hands over native float32/float64 only; this
/// is the second guard, since a view of byte-swapped data would read garbage.
template <typename F>
auto with_points(const py::array& points, const py::object& intensity, F&& f) {
  const auto n = static_cast<std::size_t>(points.ndim() == 2 ? points.shape(0) : 0);
  const bool is_f32 = is_native_float(points.dtype(), 4);
  if (!is_f32 && !is_native_float(points.dtype(), 8)) {
    throw py::type_error("points must be native-endian float32 or float64, got dtype " +
                         dtype_name(points.dtype()));
  }
  if (!intensity.is_none()) {
    if (!py::isinstance<py::array>(intensity)) {
      throw py::type_error("intensity must be a NumPy array or None");
    }
    const auto dt = py::reinterpret_borrow<py::array>(intensity).dtype();
    if (!is_native_float(dt, points.dtype().itemsize())) {
      throw py::type_error("intensity must have the points' dtype (" +
                           dtype_name(points.dtype()) + "), got dtype " + dtype_name(dt));
    }
  }
  if (is_f32) {
    return f(points_view<float>(points, "points"), values_view<float>(intensity, n, "intensity"));
  }
  return f(points_view<double>(points, "points"), values_view<double>(intensity, n, "intensity"));
}

Points3f contiguous_points(const py::array_t<float, py::array::c_style>& a, const char* name) {
  if (a.ndim() != 2 || a.shape(1) != 3) {
    throw std::invalid_argument(std::string(name) + " must have shape (N, 3)");
  }
  return Points3f(a.data(), a.data() + a.size());
}

py::dict cloud_to_dict(SurfelCloud&& c) {
  const auto m = static_cast<py::ssize_t>(c.radii.size());
  py::dict d;
  d["positions"] = to_numpy(std::move(c.positions), {m, 3});
  d["normals"] = to_numpy(std::move(c.normals), {m, 3});
  d["radii"] = to_numpy(std::move(c.radii), {m});
  d["valid"] = to_numpy(std::move(c.valid), {m}).attr("view")("bool");
  d["intensity"] = c.intensity.empty() && m > 0 ? py::none()
                                               : py::object(to_numpy(std::move(c.intensity), {m}));
  d["num_input"] = c.num_input;
  d["num_skipped"] = c.num_skipped;
  d["num_voxels"] = c.num_voxels;
  py::dict t;
  t["downsample"] = c.timings.downsample;
  t["index"] = c.timings.index;
  t["knn_pca"] = c.timings.knn_pca;
  t["radius"] = c.timings.radius;
  t["sampling"] = c.timings.sampling;
  d["timings"] = t;
  return d;
}

}  // namespace

void define_preprocess(py::module_& m) {
  m.def(
      "voxel_downsample",
      [](const py::array& points, const py::object& intensity, double voxel_size, int num_threads) {
        VoxelCloud v = with_points(points, intensity, [&](auto pv, auto iv) {
          py::gil_scoped_release release;
          return voxel_downsample(pv, iv, voxel_size, num_threads);
        });
        const auto n = static_cast<py::ssize_t>(v.size());
        std::vector<float> centroids(v.centroids.begin(), v.centroids.end());
        py::object inten = py::none();
        if (!v.intensity.empty()) inten = to_numpy(std::move(v.intensity), {n});
        return py::make_tuple(to_numpy(std::move(centroids), {n, 3}), inten,
                              to_numpy(std::move(v.counts), {n}), v.num_skipped);
      },
      py::arg("points"), py::arg("intensity"), py::arg("voxel_size"), py::arg("num_threads"));

  m.def(
      "knn_search",
      [](const py::array_t<float, py::array::c_style>& points,
         const py::array_t<float, py::array::c_style>& queries, int k, int num_threads) {
        const Points3f pts = contiguous_points(points, "points");
        const Points3f qs = contiguous_points(queries, "queries");
        const std::size_t nq = qs.size() / 3;
        std::vector<std::int64_t> idx(nq * static_cast<std::size_t>(std::max(k, 0)));
        std::vector<float> d2(idx.size());
        {
          py::gil_scoped_release release;
          KnnIndex index(pts.data(), pts.size() / 3);
          index.search(qs.data(), nq, k, idx.data(), d2.data(), num_threads);
        }
        const auto q = static_cast<py::ssize_t>(nq);
        return py::make_tuple(to_numpy(std::move(idx), {q, k}), to_numpy(std::move(d2), {q, k}));
      },
      py::arg("points"), py::arg("queries"), py::arg("k"), py::arg("num_threads"));

  m.def(
      "farthest_point_sampling",
      [](const py::array_t<float, py::array::c_style>& points, std::size_t num_samples,
         std::uint64_t seed, int num_threads) {
        const Points3f pts = contiguous_points(points, "points");
        std::vector<std::int64_t> idx;
        {
          py::gil_scoped_release release;
          idx = farthest_point_sampling(pts, num_samples, seed, num_threads);
        }
        const auto n = static_cast<py::ssize_t>(idx.size());
        return to_numpy(std::move(idx), {n});
      },
      py::arg("points"), py::arg("num_samples"), py::arg("seed"), py::arg("num_threads"));

  m.def(
      "make_surfels",
      [](const py::array& points, const py::object& intensity, double voxel_size, int k,
         std::size_t num_surfels, std::uint64_t seed, const std::array<double, 3>& sensor_origin,
         const py::array_t<double, py::array::c_style | py::array::forcecast>& camera_axes,
         const py::array_t<double, py::array::c_style | py::array::forcecast>& camera_half_fov,
         double min_range, double max_range, const std::string& radius_mode,
         double density_scale, double intensity_scale, int num_threads) {
        SurfelParams p;
        p.voxel_size = voxel_size;
        p.k = k;
        p.num_surfels = num_surfels;
        p.seed = seed;
        p.sensor_origin = Eigen::Vector3d(sensor_origin[0], sensor_origin[1], sensor_origin[2]);
        if (camera_axes.ndim() != 2 || camera_axes.shape(1) != 3 || camera_half_fov.ndim() != 1 ||
            camera_half_fov.shape(0) != camera_axes.shape(0)) {
          throw std::invalid_argument("cameras: axes must be (C, 3) with one field of view each");
        }
        for (py::ssize_t c = 0; c < camera_axes.shape(0); ++c) {
          Camera cam;
          cam.axis = Eigen::Vector3d(camera_axes.at(c, 0), camera_axes.at(c, 1), camera_axes.at(c, 2));
          cam.half_fov = camera_half_fov.at(c);
          p.radius.cameras.push_back(cam);
        }
        p.radius.min_range = min_range;
        p.radius.max_range = max_range;
        if (radius_mode == "perspective") {
          p.radius_mode = RadiusMode::Perspective;
        } else if (radius_mode == "density") {
          p.radius_mode = RadiusMode::Density;
        } else {
          throw std::invalid_argument("radius_mode must be 'perspective' or 'density'");
        }
        p.density_scale = density_scale;
        p.intensity_scale = intensity_scale;
        p.num_threads = num_threads;
        SurfelCloud cloud = with_points(points, intensity, [&](auto pv, auto iv) {
          py::gil_scoped_release release;
          return make_surfels(pv, iv, p);
        });
        return cloud_to_dict(std::move(cloud));
      },
      py::arg("points"), py::arg("intensity"), py::arg("voxel_size"), py::arg("k"),
      py::arg("num_surfels"), py::arg("seed"), py::arg("sensor_origin"), py::arg("camera_axes"),
      py::arg("camera_half_fov"), py::arg("min_range"), py::arg("max_range"),
      py::arg("radius_mode"), py::arg("density_scale"), py::arg("intensity_scale"),
      py::arg("num_threads"));
}

}  // namespace surfelcore::bindings
