// KPConv inner loops for the network's inference path (gcnet.model.kpconv). The arrays come
// from CPU torch tensors through .numpy(): contiguous float32 / int64, no copies.
#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/nn/kpconv_ops.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

using Floats = py::array_t<float, py::array::c_style>;
using Indices = py::array_t<int64_t, py::array::c_style>;

void require(bool ok, const std::string& message) {
  if (!ok) throw std::invalid_argument(message);
}

void check_rows(const Floats& a, size_t cols, const char* name) {
  require(a.ndim() == 2 && (cols == 0 || static_cast<size_t>(a.shape(1)) == cols),
          std::string(name) + (cols == 3 ? " must have shape (N, 3)" : " must be a 2-D array"));
}

py::array_t<float> kernel_influence(const Floats& queries, const Floats& supports, const Indices& neighbors,
                                    const Floats& kernel_points, double sigma, int num_threads, double eps) {
  check_rows(queries, 3, "queries");
  check_rows(supports, 3, "supports");
  check_rows(kernel_points, 3, "kernel_points");
  require(neighbors.ndim() == 2 && neighbors.shape(0) == queries.shape(0),
          "neighbors must have shape (M, K) with M = len(queries)");
  const size_t m = queries.shape(0), k = neighbors.shape(1), p = kernel_points.shape(0);
  py::array_t<float> out({static_cast<py::ssize_t>(m), static_cast<py::ssize_t>(p), static_cast<py::ssize_t>(k)});
  float* dst = out.mutable_data();
  const int threads = gcnet::resolve_num_threads(num_threads);
  {
    py::gil_scoped_release release;
    gcnet::kernel_influence(queries.data(), m, supports.data(), supports.shape(0), neighbors.data(), k,
                            kernel_points.data(), p, static_cast<float>(sigma), static_cast<float>(eps), dst, threads);
  }
  return out;
}

py::array_t<float> kernel_aggregate(const Floats& features, const Indices& neighbors, const Floats& weights,
                                    int num_threads) {
  check_rows(features, 0, "features");
  require(neighbors.ndim() == 2, "neighbors must have shape (M, K)");
  require(weights.ndim() == 3 && weights.shape(0) == neighbors.shape(0) && weights.shape(2) == neighbors.shape(1),
          "weights must have shape (M, P, K) matching neighbors (M, K)");
  const size_t m = neighbors.shape(0), k = neighbors.shape(1), p = weights.shape(1), c = features.shape(1);
  py::array_t<float> out({static_cast<py::ssize_t>(m), static_cast<py::ssize_t>(p), static_cast<py::ssize_t>(c)});
  float* dst = out.mutable_data();
  const int threads = gcnet::resolve_num_threads(num_threads);
  {
    py::gil_scoped_release release;
    gcnet::kernel_aggregate(features.data(), features.shape(0), c, neighbors.data(), m, k, weights.data(), p, dst,
                            threads);
  }
  return out;
}

py::array_t<float> neighbor_max(const Floats& features, const Indices& neighbors, int num_threads) {
  check_rows(features, 0, "features");
  require(neighbors.ndim() == 2, "neighbors must have shape (M, K)");
  const size_t m = neighbors.shape(0), k = neighbors.shape(1), c = features.shape(1);
  py::array_t<float> out({static_cast<py::ssize_t>(m), static_cast<py::ssize_t>(c)});
  float* dst = out.mutable_data();
  const int threads = gcnet::resolve_num_threads(num_threads);
  {
    py::gil_scoped_release release;
    gcnet::neighbor_max(features.data(), features.shape(0), c, neighbors.data(), m, k, dst, threads);
  }
  return out;
}

}  // namespace

void bind_kpconv(py::module_& m) {
  m.def("kernel_influence", &kernel_influence, py::arg("queries"), py::arg("supports"), py::arg("neighbors"),
        py::arg("kernel_points"), py::arg("sigma"), py::arg("num_threads"), py::arg("eps") = 0.0);
  m.def("kernel_aggregate", &kernel_aggregate, py::arg("features"), py::arg("neighbors"), py::arg("weights"),
        py::arg("num_threads"));
  m.def("neighbor_max", &neighbor_max, py::arg("features"), py::arg("neighbors"), py::arg("num_threads"));
}
