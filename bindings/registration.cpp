// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Binding of the fine alignment. The surfel arrays are borrowed (C-contiguous float32, checked by
// the Python layer and again here), and the GIL is released around the C++ work.
#include "surfelcore/registration.hpp"

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <string>
#include <vector>

namespace surfelcore::bindings {

namespace py = pybind11;

namespace {

using FloatArray = py::array_t<float, py::array::c_style>;

SurfelsView surfels_view(const FloatArray& positions, const FloatArray& normals,
                         const FloatArray& weights, const std::string& name) {
  if (positions.ndim() != 2 || positions.shape(1) != 3) {
    throw std::invalid_argument(name + " positions must have shape (M, 3)");
  }
  const py::ssize_t m = positions.shape(0);
  if (normals.ndim() != 2 || normals.shape(0) != m || normals.shape(1) != 3) {
    throw std::invalid_argument(name + " normals must have shape (M, 3) like its positions");
  }
  if (weights.ndim() != 1 || weights.shape(0) != m) {
    throw std::invalid_argument(name + " weights must have shape (M,) like its positions");
  }
  return {positions.data(), normals.data(), weights.data(), static_cast<std::size_t>(m)};
}

ResidualType residual_from(const std::string& s) {
  if (s == "point_to_plane") return ResidualType::PointToPlane;
  if (s == "symmetric") return ResidualType::Symmetric;
  if (s == "plane_to_plane") return ResidualType::PlaneToPlane;
  throw std::invalid_argument("residual must be 'point_to_plane', 'symmetric' or 'plane_to_plane'");
}

RobustKernel kernel_from(const std::string& s) {
  if (s == "none") return RobustKernel::None;
  if (s == "huber") return RobustKernel::Huber;
  if (s == "geman_mcclure") return RobustKernel::GemanMcClure;
  throw std::invalid_argument("kernel must be 'none', 'huber' or 'geman_mcclure'");
}

}  // namespace

void define_registration(py::module_& m) {
  m.def(
      "refine_pose",
      [](const FloatArray& src_positions, const FloatArray& src_normals,
         const FloatArray& src_weights, const FloatArray& tgt_positions,
         const FloatArray& tgt_normals, const FloatArray& tgt_weights,
         const py::array_t<double, py::array::c_style | py::array::forcecast>& initials,
         const std::string& residual, const std::string& kernel, double max_correspondence_distance,
         double kernel_scale, double kernel_scale_initial, double kernel_anneal,
         double min_normal_cosine, double plane_epsilon, double inlier_distance, int max_iterations,
         double rotation_epsilon, double translation_epsilon, std::size_t min_correspondences,
         int num_threads) {
        const SurfelsView source = surfels_view(src_positions, src_normals, src_weights, "source");
        const SurfelsView target = surfels_view(tgt_positions, tgt_normals, tgt_weights, "target");
        if (initials.ndim() != 3 || initials.shape(1) != 4 || initials.shape(2) != 4) {
          throw std::invalid_argument("initial must be a (4, 4) pose or a (K, 4, 4) stack");
        }
        std::vector<Eigen::Matrix4d> starts(static_cast<std::size_t>(initials.shape(0)));
        for (std::size_t k = 0; k < starts.size(); ++k) {
          // Row-major (K, 4, 4) input, one pose per start.
          starts[k] = Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>>(
              initials.data() + 16 * k);
        }
        RefineParams p;
        p.residual = residual_from(residual);
        p.kernel = kernel_from(kernel);
        p.max_correspondence_distance = max_correspondence_distance;
        p.kernel_scale = kernel_scale;
        p.kernel_scale_initial = kernel_scale_initial;
        p.kernel_anneal = kernel_anneal;
        p.min_normal_cosine = min_normal_cosine;
        p.plane_epsilon = plane_epsilon;
        p.inlier_distance = inlier_distance;
        p.max_iterations = max_iterations;
        p.rotation_epsilon = rotation_epsilon;
        p.translation_epsilon = translation_epsilon;
        p.min_correspondences = min_correspondences;
        p.num_threads = num_threads;
        std::vector<RefineOutput> results;
        {
          py::gil_scoped_release release;
          results = refine(source, target, starts, p);
        }
        py::list out;
        for (const RefineOutput& r : results) {
          py::dict d;
          d["transformation"] = r.transformation;
          d["iterations"] = r.iterations;
          d["converged"] = r.converged;
          d["fitness"] = r.fitness;
          d["rmse"] = r.rmse;
          d["num_inliers"] = r.num_inliers;
          d["num_correspondences"] = r.num_correspondences;
          out.append(d);
        }
        return out;
      },
      py::arg("src_positions"), py::arg("src_normals"), py::arg("src_weights"),
      py::arg("tgt_positions"), py::arg("tgt_normals"), py::arg("tgt_weights"), py::arg("initials"),
      py::arg("residual"), py::arg("kernel"), py::arg("max_correspondence_distance"),
      py::arg("kernel_scale"), py::arg("kernel_scale_initial"), py::arg("kernel_anneal"),
      py::arg("min_normal_cosine"), py::arg("plane_epsilon"), py::arg("inlier_distance"),
      py::arg("max_iterations"), py::arg("rotation_epsilon"), py::arg("translation_epsilon"),
      py::arg("min_correspondences"), py::arg("num_threads"));
}

}  // namespace surfelcore::bindings
