#include <pybind11/stl.h>

#include <string>

#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/sampling/pyramid.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

py::dict kpconv_pyramid(const py::array& points, const py::object& lengths, double first_voxel, int64_t num_levels,
                        double conv_radius, const std::vector<int64_t>& neighbor_limits, int64_t upsample_neighbors,
                        const std::string& row_order, const std::string& search, int num_threads) {
  if (num_levels < 1) throw std::invalid_argument("num_levels must be >= 1, got " + std::to_string(num_levels));
  if (row_order != "sorted" && row_order != "kpconv")
    throw std::invalid_argument("row_order must be \"sorted\" or \"kpconv\", got \"" + row_order + "\"");
  if (search != "fast" && search != "kpconv")
    throw std::invalid_argument("search must be \"fast\" or \"kpconv\", got \"" + search + "\"");
  const int threads = gcnet::resolve_num_threads(num_threads);
  const auto lens = to_lengths(lengths);
  gcnet::PyramidParams params;
  params.first_voxel = first_voxel;
  params.num_levels = static_cast<size_t>(num_levels);
  params.conv_radius = conv_radius;
  params.neighbor_limits = neighbor_limits;
  params.upsample_neighbors = upsample_neighbors;
  params.rows = row_order == "kpconv" ? gcnet::PyramidRows::kKPConv : gcnet::PyramidRows::kSorted;
  params.search = search == "kpconv" ? gcnet::PyramidSearch::kKPConv : gcnet::PyramidSearch::kFast;
  std::vector<gcnet::PyramidLevel> levels = with_points(points, "points", [&](const auto* data, size_t n) {
    const auto offsets = gcnet::offsets_from_lengths(lens, n, "lengths");
    py::gil_scoped_release release;
    return gcnet::kpconv_pyramid(data, offsets, params, threads);
  });

  py::list pts, lens_out, neighbors, subsampling, upsampling, parents;
  for (size_t l = 0; l < levels.size(); ++l) {
    gcnet::PyramidLevel& level = levels[l];
    const auto n = static_cast<py::ssize_t>(level.points.size() / 3);
    const auto b = static_cast<py::ssize_t>(level.lengths.size());
    const auto next = l + 1 < levels.size() ? static_cast<py::ssize_t>(levels[l + 1].points.size() / 3) : 0;
    pts.append(to_numpy(std::move(level.points), {n, 3}));
    lens_out.append(to_numpy(std::move(level.lengths), {b}));
    neighbors.append(neighbor_indices_to_numpy(std::move(level.neighbors), n));
    if (l + 1 < levels.size()) {
      subsampling.append(neighbor_indices_to_numpy(std::move(level.subsampling), next));
      upsampling.append(neighbor_indices_to_numpy(std::move(level.upsampling), n));
      parents.append(to_numpy(std::move(level.parents), {n}));
    }
  }
  py::dict out;
  out["points"] = pts;
  out["lengths"] = lens_out;
  out["neighbors"] = neighbors;
  out["subsampling"] = subsampling;
  out["upsampling"] = upsampling;
  out["parents"] = parents;
  return out;
}

}  // namespace

void bind_pyramid(py::module_& m) {
  m.def("kpconv_pyramid", &kpconv_pyramid, py::arg("points"), py::arg("lengths"), py::arg("first_voxel"),
        py::arg("num_levels"), py::arg("conv_radius"), py::arg("neighbor_limits"), py::arg("upsample_neighbors"),
        py::arg("row_order"), py::arg("search"), py::arg("num_threads"));
}
