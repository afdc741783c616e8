#include <optional>

#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/search/kpconv_neighbors.hpp"
#include "gcnet/search/neighbors.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

// Queries and supports re-centred on the supports' centres.
struct SearchInputs {
  gcnet::StackedCloud queries, supports;
};

SearchInputs prepare(const py::array& queries, const py::array& supports, const py::object& query_lengths,
                     const py::object& support_lengths, int threads) {
  const auto qlen = to_lengths(query_lengths), slen = to_lengths(support_lengths);
  if (qlen.has_value() != slen.has_value())
    throw std::invalid_argument("query_lengths and support_lengths must be given together");
  SearchInputs in;
  in.supports = with_points(supports, "supports", [&](const auto* data, size_t n) {
    auto offsets = gcnet::offsets_from_lengths(slen, n, "support_lengths");
    py::gil_scoped_release release;
    return gcnet::make_stacked_cloud(data, std::move(offsets), "supports", threads);
  });
  in.queries = with_points(queries, "queries", [&](const auto* data, size_t n) {
    auto offsets = gcnet::offsets_from_lengths(qlen, n, "query_lengths");
    if (offsets.size() != in.supports.offsets.size())
      throw std::invalid_argument("query_lengths and support_lengths must describe the same number of clouds");
    py::gil_scoped_release release;
    return gcnet::make_stacked_cloud(data, std::move(offsets), "queries", threads, &in.supports.centres);
  });
  return in;
}

py::tuple lists_to_numpy(gcnet::NeighborLists&& lists, size_t num_queries, bool with_distances) {
  const auto nq = static_cast<py::ssize_t>(num_queries), k = static_cast<py::ssize_t>(lists.k);
  py::object distances = py::none();
  if (with_distances) distances = to_numpy(std::move(lists.distances), {nq, k});
  return py::make_tuple(neighbor_indices_to_numpy(std::move(lists), nq), distances);
}

py::tuple radius_neighbors(const py::array& queries, const py::array& supports, double radius, int64_t max_neighbors,
                           const py::object& query_lengths, const py::object& support_lengths, bool return_distances,
                           int num_threads) {
  const int threads = gcnet::resolve_num_threads(num_threads);
  SearchInputs in = prepare(queries, supports, query_lengths, support_lengths, threads);
  gcnet::NeighborLists lists;
  {
    py::gil_scoped_release release;
    const gcnet::SearchIndex index = gcnet::build_radius_index(
        in.supports, radius, max_neighbors > 0 ? static_cast<size_t>(max_neighbors) : 0, threads);
    lists = gcnet::radius_neighbors(in.queries, in.supports, index, radius, max_neighbors, return_distances, threads);
  }
  return lists_to_numpy(std::move(lists), in.queries.size(), return_distances);
}

// KPConv's batch_query: on the caller's coordinates in float32, not re-centred (see
// kpconv_neighbors.hpp). nanoflann_traversal (tests only) searches with nanoflann's own
// findNeighbors instead of our traversal of its tree.
py::tuple kpconv_radius_neighbors(const py::array& queries, const py::array& supports, double radius,
                                  int64_t max_neighbors, const py::object& query_lengths,
                                  const py::object& support_lengths, bool return_distances, int num_threads,
                                  bool nanoflann_traversal) {
  const int threads = gcnet::resolve_num_threads(num_threads);
  const auto qlen = to_lengths(query_lengths), slen = to_lengths(support_lengths);
  if (qlen.has_value() != slen.has_value())
    throw std::invalid_argument("query_lengths and support_lengths must be given together");
  std::optional<gcnet::KPConvTrees> trees;
  with_points(supports, "supports", [&](const auto* data, size_t n) {
    const auto offsets = gcnet::offsets_from_lengths(slen, n, "support_lengths");
    py::gil_scoped_release release;
    trees.emplace(data, offsets, radius, threads);
  });
  size_t num_queries = 0;
  gcnet::NeighborLists lists = with_points(queries, "queries", [&](const auto* data, size_t n) {
    const auto offsets = gcnet::offsets_from_lengths(qlen, n, "query_lengths");
    if (offsets.size() != trees->offsets().size())
      throw std::invalid_argument("query_lengths and support_lengths must describe the same number of clouds");
    num_queries = n;
    py::gil_scoped_release release;
    return gcnet::kpconv_radius_neighbors(
        data, offsets, *trees, radius, max_neighbors, return_distances, threads,
        nanoflann_traversal ? gcnet::KPConvTraversal::kNanoflann : gcnet::KPConvTraversal::kOwn);
  });
  return lists_to_numpy(std::move(lists), num_queries, return_distances);
}

py::tuple knn(const py::array& queries, const py::array& supports, int64_t k, const py::object& query_lengths,
              const py::object& support_lengths, int num_threads) {
  if (k < 1) throw std::invalid_argument("k must be >= 1, got " + std::to_string(k));
  const int threads = gcnet::resolve_num_threads(num_threads);
  SearchInputs in = prepare(queries, supports, query_lengths, support_lengths, threads);
  gcnet::NeighborLists lists;
  {
    py::gil_scoped_release release;
    const gcnet::SearchIndex index = gcnet::build_knn_index(in.supports, static_cast<size_t>(k), threads);
    lists = gcnet::knn(in.queries, in.supports, index, static_cast<size_t>(k), threads);
  }
  return lists_to_numpy(std::move(lists), in.queries.size(), true);
}

}  // namespace

void bind_neighbors(py::module_& m) {
  m.def("radius_neighbors", &radius_neighbors, py::arg("queries"), py::arg("supports"), py::arg("radius"),
        py::arg("max_neighbors"), py::arg("query_lengths"), py::arg("support_lengths"), py::arg("return_distances"),
        py::arg("num_threads"));
  m.def("kpconv_radius_neighbors", &kpconv_radius_neighbors, py::arg("queries"), py::arg("supports"), py::arg("radius"),
        py::arg("max_neighbors"), py::arg("query_lengths"), py::arg("support_lengths"), py::arg("return_distances"),
        py::arg("num_threads"), py::arg("nanoflann_traversal") = false);
  m.def("knn", &knn, py::arg("queries"), py::arg("supports"), py::arg("k"), py::arg("query_lengths"),
        py::arg("support_lengths"), py::arg("num_threads"));
}
