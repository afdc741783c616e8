#include <pybind11/eigen.h>

#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/registration/icp.hpp"
#include "gcnet/registration/ransac.hpp"
#include "gcnet/registration/rigid.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {
using Points32 = py::array_t<float, py::array::c_style>;

void check_pairs(const Points32& src, const Points32& tgt) {
  if (src.ndim() != 2 || src.shape(1) != 3 || tgt.ndim() != 2 || tgt.shape(1) != 3 || src.shape(0) != tgt.shape(0))
    throw std::invalid_argument("corresponding points must be two (M, 3) arrays of the same length");
}

py::dict ransac(const Points32& src, const Points32& tgt, double inlier_threshold, int64_t max_iterations,
                double confidence, double edge_ratio, uint64_t seed, int num_threads, bool polish) {
  check_pairs(src, tgt);
  if (max_iterations < 1) throw std::invalid_argument("max_iterations must be >= 1");
  gcnet::RansacParams params;
  params.inlier_threshold = inlier_threshold;
  params.max_iterations = static_cast<size_t>(max_iterations);
  params.confidence = confidence;
  params.edge_ratio = edge_ratio;
  params.seed = seed;
  params.polish = polish;
  const int threads = gcnet::resolve_num_threads(num_threads);
  gcnet::RansacResult r;
  {
    py::gil_scoped_release release;
    r = gcnet::ransac(src.data(), tgt.data(), static_cast<size_t>(src.shape(0)), params, threads);
  }
  py::dict out;
  const auto m = static_cast<py::ssize_t>(r.inliers.size());
  out["transformation"] = r.transformation;
  out["inliers"] = to_numpy(std::move(r.inliers), {m});
  out["num_inliers"] = r.num_inliers;
  out["iterations"] = r.iterations;
  out["inlier_rmse"] = r.inlier_rmse;
  out["converged"] = r.converged;
  return out;
}

py::object fit_rigid(const Points32& src, const Points32& tgt, const py::object& weights) {
  check_pairs(src, tgt);
  py::array_t<float, py::array::c_style> w;
  if (!weights.is_none()) {
    w = py::array_t<float, py::array::c_style>::ensure(weights);
    if (!w || w.ndim() != 1 || w.shape(0) != src.shape(0))
      throw std::invalid_argument("weights must be a 1-D array with one weight per pair");
  }
  Eigen::Matrix4d T;
  const gcnet::DensePairs pairs{src.data(), tgt.data(), weights.is_none() ? nullptr : w.data()};
  if (!gcnet::fit_rigid(pairs, static_cast<size_t>(src.shape(0)), T)) return py::none();
  return py::cast(T);
}

py::dict icp(const Points32& source, const Points32& target, const Points32& target_normals,
             const Eigen::Matrix4d& initial, double inlier_threshold, int64_t max_iterations, int num_threads) {
  if (target_normals.ndim() != 2 || target_normals.shape(0) != target.shape(0) || target_normals.shape(1) != 3)
    throw std::invalid_argument("target_normals must have the shape of target, (M, 3)");
  const int threads = gcnet::resolve_num_threads(num_threads);
  gcnet::IcpResult r;
  {
    py::gil_scoped_release release;
    // Both clouds arrive re-centred on one shared centre: keep their coordinates as they are.
    const std::vector<Eigen::Vector3d> shared{Eigen::Vector3d::Zero()};
    const auto s = gcnet::make_stacked_cloud(source.data(), {0, source.shape(0)}, "source", threads, &shared);
    const auto t = gcnet::make_stacked_cloud(target.data(), {0, target.shape(0)}, "target", threads, &shared);
    r = gcnet::icp_point_to_plane(s, t, target_normals.data(), initial, inlier_threshold,
                                  static_cast<size_t>(std::max<int64_t>(max_iterations, 0)), threads);
  }
  py::dict out;
  out["transformation"] = r.transformation;
  out["iterations"] = r.iterations;
  out["fitness"] = r.fitness;
  out["inlier_rmse"] = r.inlier_rmse;
  return out;
}

}  // namespace

void bind_ransac(py::module_& m) {
  m.def("ransac", &ransac, py::arg("src"), py::arg("tgt"), py::arg("inlier_threshold"), py::arg("max_iterations"),
        py::arg("confidence"), py::arg("edge_ratio"), py::arg("seed"), py::arg("num_threads"),
        py::arg("polish") = true);
  m.def("fit_rigid", &fit_rigid, py::arg("src"), py::arg("tgt"), py::arg("weights"));
  m.def("icp_point_to_plane", &icp, py::arg("source"), py::arg("target"), py::arg("target_normals"), py::arg("initial"),
        py::arg("inlier_threshold"), py::arg("max_iterations"), py::arg("num_threads"));
}
