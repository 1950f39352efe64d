// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// surfelcore._pcl: PCL file readers and PCL reference implementations (test oracles and benchmark
// anchors). Kept out of _core because pcl_io pulls VTK, Boost and OpenNI into the process.
#include <omp.h>
#include <pcl/PCLPointCloud2.h>
#include <pcl/features/normal_3d.h>
#include <pcl/features/normal_3d_omp.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <pcl/pcl_config.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <stdexcept>
#include <string>

#include "surfelcore/types.hpp"

namespace py = pybind11;

namespace {

/// "path: cannot read PCD file <path>: <why>", the message every reader error carries.
std::string read_error(const std::string& kind, const std::string& path, const std::string& why) {
  return "path: cannot read " + kind + " file " + path + ": " + why;
}

const char* type_name(std::uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::BOOL: return "bool";
    case pcl::PCLPointField::INT8: return "int8";
    case pcl::PCLPointField::UINT8: return "uint8";
    case pcl::PCLPointField::INT16: return "int16";
    case pcl::PCLPointField::UINT16: return "uint16";
    case pcl::PCLPointField::INT32: return "int32";
    case pcl::PCLPointField::UINT32: return "uint32";
    case pcl::PCLPointField::INT64: return "int64";
    case pcl::PCLPointField::UINT64: return "uint64";
    case pcl::PCLPointField::FLOAT32: return "float32";
    case pcl::PCLPointField::FLOAT64: return "float64";
    default: return "unknown";
  }
}

std::size_t type_size(std::uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::BOOL:
    case pcl::PCLPointField::INT8:
    case pcl::PCLPointField::UINT8: return 1;
    case pcl::PCLPointField::INT16:
    case pcl::PCLPointField::UINT16: return 2;
    case pcl::PCLPointField::INT32:
    case pcl::PCLPointField::UINT32:
    case pcl::PCLPointField::FLOAT32: return 4;
    case pcl::PCLPointField::INT64:
    case pcl::PCLPointField::UINT64:
    case pcl::PCLPointField::FLOAT64: return 8;
    default: return 0;
  }
}

template <typename T>
double load_as_double(const std::uint8_t* src) {
  T v;
  std::memcpy(&v, src, sizeof(T));
  return static_cast<double>(v);
}

double load_value(const std::uint8_t* src, std::uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::INT8: return load_as_double<std::int8_t>(src);
    case pcl::PCLPointField::UINT8: return load_as_double<std::uint8_t>(src);
    case pcl::PCLPointField::INT16: return load_as_double<std::int16_t>(src);
    case pcl::PCLPointField::UINT16: return load_as_double<std::uint16_t>(src);
    case pcl::PCLPointField::INT32: return load_as_double<std::int32_t>(src);
    case pcl::PCLPointField::UINT32: return load_as_double<std::uint32_t>(src);
    case pcl::PCLPointField::INT64: return load_as_double<std::int64_t>(src);
    case pcl::PCLPointField::UINT64: return load_as_double<std::uint64_t>(src);
    case pcl::PCLPointField::FLOAT32: return load_as_double<float>(src);
    default: return load_as_double<double>(src);  // FLOAT64, the only type left after checks
  }
}

/// One field of the blob that read_points uses, checked against the blob's layout. x, y, z must
/// be float32/float64: integer coordinates would need a scale the file does not state.
/// intensity may be any numeric type: its value is read as is. Anything else is refused rather
/// than read as zeros (what pcl::fromPCLPointCloud2 does with a type it does not expect).
const pcl::PCLPointField* find_field(const pcl::PCLPointCloud2& blob, const std::string& name,
                                     bool required, const std::string& kind,
                                     const std::string& path) {
  const pcl::PCLPointField* found = nullptr;
  for (const auto& f : blob.fields) {
    if (f.name != name) continue;
    if (found)
      throw std::invalid_argument(read_error(kind, path, "field " + name + " appears twice"));
    found = &f;
  }
  if (!found) {
    if (required) throw std::invalid_argument(read_error(kind, path, "no field " + name));
    return nullptr;
  }
  const bool is_float = found->datatype == pcl::PCLPointField::FLOAT32 ||
                        found->datatype == pcl::PCLPointField::FLOAT64;
  const bool numeric =
      type_size(found->datatype) != 0 && found->datatype != pcl::PCLPointField::BOOL;
  if (name == "intensity" ? !numeric : !is_float)
    throw std::invalid_argument(read_error(
        kind, path,
        "field " + name + " has type " + type_name(found->datatype) +
            (name == "intensity" ? " (need a number)" : " (need float32 or float64)")));
  if (found->count != 1)
    throw std::invalid_argument(read_error(kind, path,
                                           "field " + name + " has " +
                                               std::to_string(found->count) +
                                               " values per point (need 1)"));
  if (static_cast<std::size_t>(found->offset) + type_size(found->datatype) > blob.point_step)
    throw std::invalid_argument(
        read_error(kind, path, "field " + name + " lies outside the point"));
  return found;
}

/// Points as float64 when any of x, y, z is stored as float64 (as read_points returns a float64
/// .npy: no precision is dropped), else float32; intensity likewise from its own field.
py::tuple cloud2_to_numpy(const pcl::PCLPointCloud2& blob, const std::string& kind,
                          const std::string& path) {
  const pcl::PCLPointField* xyz[3] = {find_field(blob, "x", true, kind, path),
                                      find_field(blob, "y", true, kind, path),
                                      find_field(blob, "z", true, kind, path)};
  const pcl::PCLPointField* inten = find_field(blob, "intensity", false, kind, path);
  const std::size_t n = static_cast<std::size_t>(blob.width) * blob.height;
  const std::size_t step = blob.point_step;
  if (n == 0) throw std::invalid_argument(read_error(kind, path, "no points"));
  // Rows are contiguous in every blob PCL's readers build (row_step = width * point_step);
  // anything else is refused rather than read out of bounds.
  if (blob.row_step != static_cast<std::size_t>(blob.width) * step || blob.data.size() < n * step)
    throw std::invalid_argument(read_error(kind, path, "the data is shorter than the header says"));
  const bool f64 = std::any_of(std::begin(xyz), std::end(xyz), [](const pcl::PCLPointField* f) {
    return f->datatype == pcl::PCLPointField::FLOAT64;
  });
  const auto np = static_cast<py::ssize_t>(n);
  py::array pts = f64 ? py::array(py::array_t<double>({np, py::ssize_t{3}}))
                      : py::array(py::array_t<float>({np, py::ssize_t{3}}));
  const std::uint8_t* base = blob.data.data();
  for (int c = 0; c < 3; ++c) {
    const std::uint8_t* src = base + xyz[c]->offset;
    const std::uint8_t dt = xyz[c]->datatype;
    if (f64) {
      auto* dst = static_cast<double*>(pts.mutable_data()) + c;
      for (std::size_t i = 0; i < n; ++i) dst[3 * i] = load_value(src + i * step, dt);
    } else {
      auto* dst = static_cast<float*>(pts.mutable_data()) + c;
      for (std::size_t i = 0; i < n; ++i) std::memcpy(dst + 3 * i, src + i * step, sizeof(float));
    }
  }
  if (!inten) return py::make_tuple(pts, py::none());
  const std::uint8_t* src = base + inten->offset;
  if (inten->datatype == pcl::PCLPointField::FLOAT64) {
    py::array_t<double> out(np);
    double* dst = out.mutable_data();
    for (std::size_t i = 0; i < n; ++i) dst[i] = load_value(src + i * step, inten->datatype);
    return py::make_tuple(pts, out);
  }
  py::array_t<float> out(np);
  float* dst = out.mutable_data();
  for (std::size_t i = 0; i < n; ++i)
    dst[i] = static_cast<float>(load_value(src + i * step, inten->datatype));
  return py::make_tuple(pts, out);
}

/// Runs a PCL reader, turning every way it can fail into a Python exception naming the file: a
/// std::exception escaping a pybind11 function would otherwise lose the file name, and one PCL
/// throws from a noexcept path would terminate the interpreter.
template <typename Load>
py::tuple read_with_pcl(const std::string& kind, const std::string& path, Load load) {
  // PCL segfaults or hangs on some malformed headers, folders and FIFOs: the package's own
  // header check (surfelcore.io) runs first, whoever calls, and raises its Python error.
  py::module_::import("surfelcore.io").attr("_check_for_pcl")(path, kind);
  pcl::PCLPointCloud2 blob;
  int rc = -1;
  try {
    rc = load(blob);
  } catch (const std::bad_alloc&) {
    PyErr_SetString(PyExc_MemoryError,
                    read_error(kind, path, "out of memory while PCL read it").c_str());
    throw py::error_already_set();
  } catch (const std::exception& e) {
    throw std::invalid_argument(read_error(kind, path, std::string("PCL failed: ") + e.what()));
  }
  if (rc != 0) throw std::invalid_argument(read_error(kind, path, "PCL could not parse it"));
  return cloud2_to_numpy(blob, kind, path);
}

pcl::PointCloud<pcl::PointXYZ>::Ptr to_pcl(const py::array_t<float, py::array::c_style>& a) {
  if (a.ndim() != 2 || a.shape(1) != 3)
    throw std::invalid_argument("points must have shape (N, 3)");
  auto cloud = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  cloud->resize(static_cast<std::size_t>(a.shape(0)));
  auto r = a.unchecked<2>();
  for (py::ssize_t i = 0; i < a.shape(0); ++i) {
    (*cloud)[static_cast<std::size_t>(i)] = pcl::PointXYZ(r(i, 0), r(i, 1), r(i, 2));
  }
  return cloud;
}

/// The cloud for a PCL kd-tree: its nearestKSearch asserts (aborting the process) on a NaN or
/// infinite coordinate, so those are refused here.
pcl::PointCloud<pcl::PointXYZ>::Ptr searchable_cloud(
    const py::array_t<float, py::array::c_style>& points) {
  auto cloud = to_pcl(points);
  for (const auto& p : *cloud) {
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z)) {
      throw std::invalid_argument("points must be finite (PCL's kd-tree aborts on NaN or Inf)");
    }
  }
  return cloud;
}

/// The anchors' checks: k >= 1, a positive finite voxel, and num_threads in [1, the core's cap]
/// (PCL takes it unsigned: -1 became 4294967295, and libgomp exits or segfaults on a huge team).
void check_anchor_args(int k, const float* voxel_size, int num_threads) {
  if (k < 1) throw std::invalid_argument("k must be at least 1");
  if (voxel_size != nullptr && !(std::isfinite(*voxel_size) && *voxel_size > 0.0f)) {
    throw std::invalid_argument("voxel_size must be positive and finite");
  }
  const int cap = surfelcore::max_threads();
  if (num_threads < 1 || num_threads > cap) {
    throw std::invalid_argument("num_threads must be in [1, " + std::to_string(cap) + "], got " +
                                std::to_string(num_threads));
  }
}

py::array_t<float> normals_to_numpy(const pcl::PointCloud<pcl::Normal>& normals) {
  const auto n = static_cast<py::ssize_t>(normals.size());
  py::array_t<float> out({n, py::ssize_t{3}});
  auto o = out.mutable_unchecked<2>();
  for (py::ssize_t i = 0; i < n; ++i) {
    const auto& nn = normals[static_cast<std::size_t>(i)];
    o(i, 0) = nn.normal_x;
    o(i, 1) = nn.normal_y;
    o(i, 2) = nn.normal_z;
  }
  return out;
}

/// PCL's VoxelGrid with a cubic leaf: the downsampling step of both benchmark anchors.
void voxel_filter(const pcl::PointCloud<pcl::PointXYZ>::Ptr& cloud, float voxel_size,
                  pcl::PointCloud<pcl::PointXYZ>& down) {
  pcl::VoxelGrid<pcl::PointXYZ> vg;
  vg.setInputCloud(cloud);
  vg.setLeafSize(voxel_size, voxel_size, voxel_size);
  vg.filter(down);
}

}  // namespace

PYBIND11_MODULE(_pcl, m) {
  m.doc() = "PCL readers and reference implementations (private; loaded on first use)";

  m.def(
      "read_pcd",
      [](const std::string& path) {
        return read_with_pcl("PCD", path, [&](pcl::PCLPointCloud2& blob) {
          return pcl::io::loadPCDFile(path, blob);
        });
      },
      py::arg("path"));
  m.def(
      "read_ply",
      [](const std::string& path) {
        return read_with_pcl("PLY", path, [&](pcl::PCLPointCloud2& blob) {
          return pcl::io::loadPLYFile(path, blob);
        });
      },
      py::arg("path"));
  m.def(
      "write_pcd",
      [](const std::string& path, const py::array_t<float, py::array::c_style>& points) {
        auto cloud = to_pcl(points);
        if (pcl::io::savePCDFileBinary(path, *cloud) != 0)
          throw std::invalid_argument("path: cannot write " + path);
      },
      py::arg("path"), py::arg("points"));

  // Reference normals: pcl::NormalEstimation (serial) with a k-NN search, viewpoint-oriented.
  m.def(
      "estimate_normals",
      [](const py::array_t<float, py::array::c_style>& points, int k,
         const std::array<float, 3>& viewpoint) {
        check_anchor_args(k, nullptr, 1);
        auto cloud = searchable_cloud(points);
        pcl::PointCloud<pcl::Normal> normals;
        {
          py::gil_scoped_release release;
          pcl::NormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
          ne.setInputCloud(cloud);
          ne.setSearchMethod(pcl::make_shared<pcl::search::KdTree<pcl::PointXYZ>>());
          ne.setKSearch(k);
          ne.setViewPoint(viewpoint[0], viewpoint[1], viewpoint[2]);
          ne.compute(normals);
        }
        return normals_to_numpy(normals);
      },
      py::arg("points"), py::arg("k"), py::arg("viewpoint"));

  // Benchmark anchor: VoxelGrid + NormalEstimationOMP, the way PCL users build this pipeline.
  m.def(
      "voxel_normals",
      [](const py::array_t<float, py::array::c_style>& points, float voxel_size, int k,
         int num_threads) {
        check_anchor_args(k, &voxel_size, num_threads);
        auto cloud = searchable_cloud(points);
        auto down = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
        pcl::PointCloud<pcl::Normal> normals;
        double t_voxel = 0.0, t_normals = 0.0;
        {
          py::gil_scoped_release release;
          const double t0 = omp_get_wtime();
          voxel_filter(cloud, voxel_size, *down);
          const double t1 = omp_get_wtime();
          pcl::NormalEstimationOMP<pcl::PointXYZ, pcl::Normal> ne(
              static_cast<unsigned int>(num_threads));
          ne.setInputCloud(down);
          ne.setSearchMethod(pcl::make_shared<pcl::search::KdTree<pcl::PointXYZ>>());
          ne.setKSearch(k);
          ne.compute(normals);
          t_voxel = t1 - t0;
          t_normals = omp_get_wtime() - t1;
        }
        const auto n = static_cast<py::ssize_t>(down->size());
        py::array_t<float> pts({n, py::ssize_t{3}});
        auto p = pts.mutable_unchecked<2>();
        for (py::ssize_t i = 0; i < n; ++i) {
          p(i, 0) = (*down)[static_cast<std::size_t>(i)].x;
          p(i, 1) = (*down)[static_cast<std::size_t>(i)].y;
          p(i, 2) = (*down)[static_cast<std::size_t>(i)].z;
        }
        return py::make_tuple(pts, normals_to_numpy(normals), t_voxel, t_normals);
      },
      py::arg("points"), py::arg("voxel_size"), py::arg("k"), py::arg("num_threads"));

  m.attr("pcl_version") = PCL_VERSION_PRETTY;

  // Benchmark anchor with per-stage timings, as a C++ benchmark executable would measure it: the
  // NumPy -> pcl::PointCloud copy happens before the clock starts (PCL users already hold a PCL
  // cloud), and the outputs stay in C++. The kd-tree is built explicitly so that its cost shows
  // as a stage; NormalEstimationOMP then reuses it (Feature::initCompute only rebuilds a tree
  // whose input cloud differs). sorted=false is what Feature would create itself: normals do not
  // need distance-ordered neighbours, so this is PCL's fastest configuration.
  m.def(
      "bench_voxel_normals",
      [](const py::array_t<float, py::array::c_style>& points, float voxel_size, int k,
         int num_threads) {
        check_anchor_args(k, &voxel_size, num_threads);
        auto cloud = searchable_cloud(points);
        auto down = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
        pcl::PointCloud<pcl::Normal> normals;
        double t_voxel = 0.0, t_tree = 0.0, t_normals = 0.0;
        {
          py::gil_scoped_release release;
          const double t0 = omp_get_wtime();
          voxel_filter(cloud, voxel_size, *down);
          const double t1 = omp_get_wtime();
          auto tree = pcl::make_shared<pcl::search::KdTree<pcl::PointXYZ>>(false);
          tree->setInputCloud(down);
          const double t2 = omp_get_wtime();
          pcl::NormalEstimationOMP<pcl::PointXYZ, pcl::Normal> ne(
              static_cast<unsigned int>(num_threads));
          ne.setInputCloud(down);
          ne.setSearchMethod(tree);
          ne.setKSearch(k);
          ne.setViewPoint(0.0f, 0.0f, 0.0f);
          ne.compute(normals);
          const double t3 = omp_get_wtime();
          t_voxel = t1 - t0;
          t_tree = t2 - t1;
          t_normals = t3 - t2;
        }
        py::dict out;
        out["voxel"] = t_voxel;
        out["tree"] = t_tree;
        out["normals"] = t_normals;
        out["num_surfels"] = down->size();
        return out;
      },
      py::arg("points"), py::arg("voxel_size"), py::arg("k"), py::arg("num_threads"));
}
