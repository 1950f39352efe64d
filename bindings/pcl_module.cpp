// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// surfelcore._pcl: PCL file readers and PCL reference implementations (test oracles and benchmark
// anchors). Kept out of _core because pcl_io pulls VTK, Boost and OpenNI into the process.
#include <omp.h>
#include <pcl/PCLPointCloud2.h>
#include <pcl/conversions.h>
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
#include <stdexcept>
#include <string>

namespace py = pybind11;

namespace {

py::tuple cloud2_to_numpy(const pcl::PCLPointCloud2& blob) {
  const bool has_intensity = std::any_of(blob.fields.begin(), blob.fields.end(),
                                         [](const auto& f) { return f.name == "intensity"; });
  pcl::PointCloud<pcl::PointXYZI> cloud;
  if (has_intensity) {
    pcl::fromPCLPointCloud2(blob, cloud);
  } else {
    pcl::PointCloud<pcl::PointXYZ> xyz;
    pcl::fromPCLPointCloud2(blob, xyz);
    cloud.resize(xyz.size());
    for (std::size_t i = 0; i < xyz.size(); ++i) {
      cloud[i].x = xyz[i].x;
      cloud[i].y = xyz[i].y;
      cloud[i].z = xyz[i].z;
      cloud[i].intensity = 0.0f;
    }
  }
  const auto n = static_cast<py::ssize_t>(cloud.size());
  py::array_t<float> pts({n, py::ssize_t{3}});
  py::array_t<float> inten(n);
  auto p = pts.mutable_unchecked<2>();
  auto v = inten.mutable_unchecked<1>();
  for (py::ssize_t i = 0; i < n; ++i) {
    p(i, 0) = cloud[static_cast<std::size_t>(i)].x;
    p(i, 1) = cloud[static_cast<std::size_t>(i)].y;
    p(i, 2) = cloud[static_cast<std::size_t>(i)].z;
    v(i) = cloud[static_cast<std::size_t>(i)].intensity;
  }
  return py::make_tuple(pts, has_intensity ? py::object(inten) : py::none());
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
        pcl::PCLPointCloud2 blob;
        if (pcl::io::loadPCDFile(path, blob) != 0)
          throw std::invalid_argument("path: cannot read PCD file " + path);
        return cloud2_to_numpy(blob);
      },
      py::arg("path"));
  m.def(
      "read_ply",
      [](const std::string& path) {
        pcl::PCLPointCloud2 blob;
        if (pcl::io::loadPLYFile(path, blob) != 0)
          throw std::invalid_argument("path: cannot read PLY file " + path);
        return cloud2_to_numpy(blob);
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
        auto cloud = to_pcl(points);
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
        auto cloud = to_pcl(points);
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
        if (k < 1) throw std::invalid_argument("k must be at least 1");
        if (num_threads < 1) throw std::invalid_argument("num_threads must be at least 1");
        auto cloud = to_pcl(points);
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
