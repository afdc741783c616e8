#include <string>
#include <type_traits>

#include "conversions.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/sampling/grid.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

gcnet::GridOrder grid_order(const std::string& order) {
  if (order == "sorted") return gcnet::GridOrder::kSorted;
  if (order == "first") return gcnet::GridOrder::kFirstPoint;
  if (order == "kpconv") return gcnet::GridOrder::kKPConvHash;
  throw std::invalid_argument("order must be \"sorted\", \"first\" or \"kpconv\", got \"" + order + "\"");
}

py::tuple grid_subsample(const py::array& points, const py::object& lengths, double voxel_size,
                         const py::object& features, bool kpconv_cells, const std::string& order, int num_threads) {
  const int threads = gcnet::resolve_num_threads(num_threads);
  const gcnet::GridOrder row_order = grid_order(order);
  py::array_t<double, py::array::c_style> feats;
  size_t num_features = 0;
  const bool with_features = !features.is_none();
  if (with_features) {
    feats = py::array_t<double, py::array::c_style>::ensure(features);
    if (!feats || feats.ndim() != 2 || feats.shape(0) != points.shape(0))
      throw std::invalid_argument("features must be a C-contiguous float64 (N, F) array");
    num_features = static_cast<size_t>(feats.shape(1));
  }
  const auto lens = to_lengths(lengths);
  // Barycentres come back in the points' dtype, rounded once from their sums.
  return with_points(points, "points", [&](const auto* data, size_t n) -> py::tuple {
    using T = std::remove_cv_t<std::remove_pointer_t<decltype(data)>>;
    const auto offsets = gcnet::offsets_from_lengths(lens, n, "lengths");
    gcnet::GridResultOf<T> result;
    {
      py::gil_scoped_release release;
      result = gcnet::grid_subsample<T>(data, offsets, voxel_size, num_features ? feats.data() : nullptr, num_features,
                                        threads, kpconv_cells ? gcnet::GridCells::kKPConv : gcnet::GridCells::kOrigin,
                                        nullptr, row_order);
    }
    const auto m = static_cast<py::ssize_t>(result.points.size() / 3);
    const auto b = static_cast<py::ssize_t>(result.lengths.size());
    py::object out_features = py::none();
    if (with_features) out_features = to_numpy(std::move(result.features), {m, static_cast<py::ssize_t>(num_features)});
    return py::make_tuple(to_numpy(std::move(result.points), {m, 3}), to_numpy(std::move(result.lengths), {b}),
                          out_features);
  });
}

}  // namespace

void bind_grid(py::module_& m) {
  m.def("grid_subsample", &grid_subsample, py::arg("points"), py::arg("lengths"), py::arg("voxel_size"),
        py::arg("features"), py::arg("kpconv_cells"), py::arg("order"), py::arg("num_threads"));
}
