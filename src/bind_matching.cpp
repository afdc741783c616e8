#include <pybind11/stl.h>

#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/registration/feature_match.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {
using Features = py::array_t<float, py::array::c_style>;

py::tuple nearest_features(const Features& queries, const Features& refs, int num_threads) {
  if (queries.ndim() != 2 || refs.ndim() != 2 || queries.shape(1) != refs.shape(1))
    throw std::invalid_argument("features must be 2-D arrays with the same number of columns");
  const int threads = gcnet::resolve_num_threads(num_threads);
  const size_t n = static_cast<size_t>(queries.shape(0)), m = static_cast<size_t>(refs.shape(0));
  std::vector<int64_t> nearest(n);
  std::vector<float> sq(n);
  {
    py::gil_scoped_release release;
    gcnet::nearest_features(queries.data(), n, refs.data(), m, static_cast<size_t>(queries.shape(1)), nearest.data(),
                            sq.data(), threads);
  }
  const auto rows = static_cast<py::ssize_t>(n);
  return py::make_tuple(to_numpy(std::move(nearest), {rows}), to_numpy(std::move(sq), {rows}));
}

py::tuple consistent_voting(const std::vector<Features>& source_levels, const std::vector<Features>& target_levels,
                            const py::array_t<float, py::array::c_style>& target_points, double distance,
                            int num_threads) {
  if (source_levels.size() != target_levels.size())
    throw std::invalid_argument("src_levels and tgt_levels must hold the same number of levels");
  if (source_levels.empty()) throw std::invalid_argument("consistent voting needs at least 2 feature levels, got 0");
  const size_t ns = static_cast<size_t>(source_levels[0].shape(0)), nt = static_cast<size_t>(target_levels[0].shape(0));
  std::vector<gcnet::FeatureLevel> levels;
  for (size_t l = 0; l < source_levels.size(); ++l) {
    const auto& s = source_levels[l];
    const auto& t = target_levels[l];
    if (s.ndim() != 2 || t.ndim() != 2 || s.shape(1) != t.shape(1) || static_cast<size_t>(s.shape(0)) != ns ||
        static_cast<size_t>(t.shape(0)) != nt)
      throw std::invalid_argument("level " + std::to_string(l) +
                                  ": every source level must be (Ns, D_l) and every target level (Nt, D_l)");
    levels.push_back({s.data(), t.data(), static_cast<size_t>(s.shape(1))});
  }
  if (target_points.ndim() != 2 || target_points.shape(1) != 3 || static_cast<size_t>(target_points.shape(0)) != nt)
    throw std::invalid_argument("tgt_points must be (Nt, 3) with one row per target feature");
  const int threads = gcnet::resolve_num_threads(num_threads);
  gcnet::VotingResult voted;
  {
    py::gil_scoped_release release;
    voted = gcnet::consistent_voting(levels, ns, nt, target_points.data(), distance, threads);
  }
  const auto m = static_cast<py::ssize_t>(voted.source.size());
  return py::make_tuple(to_numpy(std::move(voted.source), {m}), to_numpy(std::move(voted.target), {m}),
                        to_numpy(std::move(voted.level), {m}));
}

}  // namespace

void bind_matching(py::module_& m) {
  m.def("nearest_features", &nearest_features, py::arg("queries"), py::arg("refs"), py::arg("num_threads"));
  m.def("consistent_voting", &consistent_voting, py::arg("src_levels"), py::arg("tgt_levels"), py::arg("tgt_points"),
        py::arg("distance"), py::arg("num_threads"));
}
