// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// surfelcore._core: the private extension module. Each domain lives in its own translation unit
// and exports a define_<domain>(module) function; this file only assembles them.
#include <omp.h>
#include <pybind11/pybind11.h>

#include "surfelcore/types.hpp"

namespace py = pybind11;

namespace surfelcore::bindings {
void define_preprocess(py::module_& m);
void define_registration(py::module_& m);
void define_network(py::module_& m);
}  // namespace surfelcore::bindings

PYBIND11_MODULE(_core, m) {
  m.doc() = "surfelcore compiled core (private: use the surfelcore package)";
  m.def("build_info", [] {
    py::dict info;
    info["version"] = SURFELCORE_VERSION;
    info["build_type"] = SURFELCORE_BUILD_TYPE;
    info["compiler"] = SURFELCORE_COMPILER;
#ifdef _OPENMP
    info["openmp"] = _OPENMP;
#else
    info["openmp"] = 0;
#endif
    info["max_threads"] = omp_get_max_threads();
    return info;
  });
  // The Python validator refuses what resolve_num_threads would: one rule, one source.
  m.def("max_threads", &surfelcore::max_threads,
        "The largest num_threads accepted: max(256, omp_get_num_procs()).");
  surfelcore::bindings::define_preprocess(m);
  surfelcore::bindings::define_registration(m);
  surfelcore::bindings::define_network(m);
}
