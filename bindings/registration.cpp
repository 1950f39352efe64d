// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Binding of the fine alignment. The surfel arrays are borrowed (C-contiguous float32, checked by
// the Python layer and again here), and the GIL is released around the C++ work.
#include "surfelcore/registration.hpp"

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <iterator>
#include <limits>
#include <memory>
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

std::string residual_name(ResidualType r) {
  switch (r) {
    case ResidualType::PointToPlane:
      return "point_to_plane";
    case ResidualType::Symmetric:
      return "symmetric";
    case ResidualType::PlaneToPlane:
      break;
  }
  return "plane_to_plane";
}

RobustKernel kernel_from(const std::string& s) {
  if (s == "none") return RobustKernel::None;
  if (s == "huber") return RobustKernel::Huber;
  if (s == "geman_mcclure") return RobustKernel::GemanMcClure;
  throw std::invalid_argument("kernel must be 'none', 'huber' or 'geman_mcclure'");
}

std::string kernel_name(RobustKernel k) {
  switch (k) {
    case RobustKernel::None:
      return "none";
    case RobustKernel::Huber:
      return "huber";
    case RobustKernel::GemanMcClure:
      break;
  }
  return "geman_mcclure";
}

/// A Python int in [lo, hi] for an integer field, else TypeError/ValueError naming the field
/// (pybind11's own caster would answer 2**31 or -1 with its "incompatible arguments" dump).
long long checked_int(const py::handle& value, const char* name, long long lo, long long hi) {
  if (PyBool_Check(value.ptr()) || !PyLong_Check(value.ptr())) {
    throw py::type_error(std::string(name) + " must be an integer, got " +
                         std::string(py::str(py::type::handle_of(value).attr("__name__"))));
  }
  int overflow = 0;
  const long long v = PyLong_AsLongLongAndOverflow(value.ptr(), &overflow);
  if (overflow != 0 || v < lo || v > hi) {
    throw py::value_error(std::string(name) + " must lie in [" + std::to_string(lo) + ", " +
                          std::to_string(hi) + "], got " + std::string(py::str(value)));
  }
  return v;
}

constexpr long long kIntMax = std::numeric_limits<int>::max();

/// The fields in declaration order: the repr, and the keyword constructor's names.
const char* const kFields[] = {"residual",
                               "kernel",
                               "max_correspondence_distance",
                               "kernel_scale",
                               "kernel_scale_initial",
                               "kernel_anneal",
                               "max_normal_angle_deg",
                               "plane_epsilon",
                               "inlier_distance",
                               "max_iterations",
                               "rotation_epsilon_deg",
                               "translation_epsilon",
                               "min_correspondences",
                               "num_threads"};

py::list results_to_list(const std::vector<RefineOutput>& results) {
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
}

/// A TargetTree with the positions array it borrows kept alive.
struct BoundTargetTree {
  FloatArray positions;
  std::unique_ptr<TargetTree> tree;
};

}  // namespace

void define_registration(py::module_& m) {
  py::class_<BoundTargetTree>(
      m, "TargetTree",
      "The exact nearest-neighbour tree of a target's (M, 3) float32 positions, built once for "
      "every refine_pose against that target (pass it as tree=, with the same positions array); "
      "the results are bitwise those of refine_pose building its own.")
      .def(py::init([](const FloatArray& positions) {
             if (positions.ndim() != 2 || positions.shape(1) != 3) {
               throw std::invalid_argument("target positions must have shape (M, 3)");
             }
             auto bound = std::make_unique<BoundTargetTree>();
             bound->positions = positions;
             const auto m = static_cast<std::size_t>(positions.shape(0));
             {
               py::gil_scoped_release release;  // the build may run beside other work
               bound->tree = std::make_unique<TargetTree>(bound->positions.data(), m);
             }
             return bound;
           }),
           py::arg("positions"))
      .def_property_readonly("size", [](const BoundTargetTree& t) {
        return static_cast<std::size_t>(t.positions.shape(0));
      });

  py::class_<RefineParams>(m, "RefineParams",
                           "Every knob of the C++ refinement. The defaults are "
                           "surfelcore.config.RefineConfig's; fields of the same name mean the "
                           "same in the same units. Keywords set fields by name.")
      .def(py::init([](const py::kwargs& kwargs) {
        RefineParams p;
        py::object self = py::cast(&p, py::return_value_policy::reference);
        for (const auto& item : kwargs) {
          const std::string key = py::str(item.first);
          if (std::find(std::begin(kFields), std::end(kFields), key) == std::end(kFields)) {
            throw py::type_error("RefineParams has no field " + key);
          }
          py::setattr(self, item.first, item.second);
        }
        return p;
      }))
      .def_property(
          "residual", [](const RefineParams& p) { return residual_name(p.residual); },
          [](RefineParams& p, const std::string& s) { p.residual = residual_from(s); })
      .def_property(
          "kernel", [](const RefineParams& p) { return kernel_name(p.kernel); },
          [](RefineParams& p, const std::string& s) { p.kernel = kernel_from(s); })
      .def_readwrite("max_correspondence_distance", &RefineParams::max_correspondence_distance)
      .def_readwrite("kernel_scale", &RefineParams::kernel_scale)
      .def_readwrite("kernel_scale_initial", &RefineParams::kernel_scale_initial)
      .def_readwrite("kernel_anneal", &RefineParams::kernel_anneal)
      .def_readwrite("max_normal_angle_deg", &RefineParams::max_normal_angle_deg)
      .def_readwrite("plane_epsilon", &RefineParams::plane_epsilon)
      .def_readwrite("inlier_distance", &RefineParams::inlier_distance)
      .def_property(
          "max_iterations", [](const RefineParams& p) { return p.max_iterations; },
          [](RefineParams& p, const py::object& v) {
            p.max_iterations = static_cast<int>(checked_int(v, "max_iterations", 0, kIntMax));
          })
      .def_readwrite("rotation_epsilon_deg", &RefineParams::rotation_epsilon_deg)
      .def_readwrite("translation_epsilon", &RefineParams::translation_epsilon)
      .def_property(
          "min_correspondences", [](const RefineParams& p) { return p.min_correspondences; },
          [](RefineParams& p, const py::object& v) {
            p.min_correspondences =
                static_cast<std::size_t>(checked_int(v, "min_correspondences", 6, kIntMax));
          })
      .def_property(
          "num_threads", [](const RefineParams& p) { return p.num_threads; },
          [](RefineParams& p, const py::object& v) {
            p.num_threads = static_cast<int>(checked_int(v, "num_threads", 0, kIntMax));
          })
      .def("__repr__", [](const py::object& self) {
        std::string s = "RefineParams(";
        for (std::size_t i = 0; i < std::size(kFields); ++i) {
          if (i > 0) s += ", ";
          s += std::string(kFields[i]) + "=" + std::string(py::repr(self.attr(kFields[i])));
        }
        return s + ")";
      });

  m.def(
      "refine_pose",
      [](const FloatArray& src_positions, const FloatArray& src_normals,
         const FloatArray& src_weights, const FloatArray& tgt_positions,
         const FloatArray& tgt_normals, const FloatArray& tgt_weights,
         const py::array_t<double, py::array::c_style | py::array::forcecast>& initials,
         const RefineParams& params, const BoundTargetTree* tree) {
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
        const RefineParams p = params;  // a copy: another thread may set fields without the GIL
        std::vector<RefineOutput> results;
        {
          py::gil_scoped_release release;
          results = tree != nullptr ? refine(source, target, *tree->tree, starts, p)
                                    : refine(source, target, starts, p);
        }
        return results_to_list(results);
      },
      py::arg("src_positions"), py::arg("src_normals"), py::arg("src_weights"),
      py::arg("tgt_positions"), py::arg("tgt_normals"), py::arg("tgt_weights"), py::arg("initials"),
      py::arg("params"), py::arg("tree") = py::none());
}

}  // namespace surfelcore::bindings
