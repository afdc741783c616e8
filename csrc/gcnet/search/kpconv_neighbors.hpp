#pragma once
// The radius neighbours of KPConv's cpp_neighbors extension (batch_query), which the KPConv,
// Predator and GCNet releases fill their batches with, reproduced list for list: the same
// points, in the same order, ties included.
//
// What the release computes, per cloud of a stacked batch: a nanoflann k-d tree (leaf size 10,
// squared L2 distance summed dimension by dimension in float32) over the cloud's float32
// support points in their order; for each query, a radius search (squared radius
// float(radius)^2 in float32, points strictly closer) with sorted results, i.e. the points in
// the order the tree's depth-first search offers them, then std::sort by squared distance
// alone. std::sort is not stable, so among points at equal distances (a millimetre-quantised
// scan has many) the order is the one libstdc++'s introsort leaves that offer order in; the
// list is then cut to the neighbour limit. We build the same tree (nanoflann's own, from the
// system package: its build is that of the release's bundled copy) over the same points in the
// same order, visit it in the order nanoflann's search does, and sort the same sequence with
// the same comparison, so with g++ the lists come out identical. Unlike the other searches of
// this core, this one works on the caller's own coordinates in float32, as the release does;
// only a cloud reaching farther than kKPConvOwnFrameRadii radii from the origin (where float32
// loses the distances' low bits) is first moved by a whole number of radii, queries and
// supports alike.

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "gcnet/search/kdtree.hpp"
#include "gcnet/search/neighbors.hpp"

namespace gcnet {

constexpr double kKPConvOwnFrameRadii = 4096;

// The release's tree over one cloud: nanoflann's, leaf size 10, over the cloud's float32
// points in their order. After the build the points are copied into the tree's leaf order, as
// x, y and z arrays, and the search is our own traversal of nanoflann's nodes: depth first,
// the child on the query's side first, the other one while nanoflann's incremental bound (the
// same float32 steps) allows, a leaf's points in leaf order, with distances computed as
// nanoflann's L2_Simple_Adaptor does. So it offers the same points in the same order as
// nanoflann's findNeighbors, which stays available as the reference.
class ReleaseTree {
 public:
  ReleaseTree(const float* xyz, size_t count);
  ReleaseTree(const ReleaseTree&) = delete;
  ReleaseTree& operator=(const ReleaseTree&) = delete;
  ~ReleaseTree();

  size_t size() const { return count_; }
  // The cloud's own index of the point at leaf position p (what the searches report).
  uint32_t original(uint32_t p) const { return original_[p]; }

  // Our traversal: calls sink.offer(d2, first, m, worst) for each leaf it visits, with the
  // squared distances d2[0..m) of the leaf positions first .. first + m - 1 and the bound
  // `worst` = sink.worstDist() at the leaf (points strictly below it are the ones nanoflann
  // offers); branches are pruned against sink.worstDist() as nanoflann prunes them.
  template <class Sink>
  void visit(const float* query, Sink& sink) const;
  // nanoflann's own findNeighbors over the same tree (leaf positions, via sink.addPoint).
  template <class Sink>
  void nanoflann_visit(const float* query, Sink& sink) const;

 private:
  size_t count_;
  CloudSlice slice_;
  std::vector<float> ordered_;      // 3 per point, leaf order: nanoflann's dataset
  std::vector<uint32_t> original_;  // leaf position -> the cloud's index
  std::vector<float> x_, y_, z_;    // leaf order
  std::unique_ptr<KDTree> tree_;
};

// The release's trees over the supports of each cloud (built for searches within `radius`,
// which sets the far-cloud move; any radius may be searched).
class KPConvTrees {
 public:
  template <class T>
  KPConvTrees(const T* supports, const std::vector<int64_t>& offsets, double radius, int num_threads);

  size_t num_clouds() const { return trees_.size(); }
  int64_t size() const { return offsets_.back(); }
  const std::vector<int64_t>& offsets() const { return offsets_; }
  const ReleaseTree* tree(size_t b) const { return trees_[b].get(); }  // null for an empty cloud
  const std::array<double, 3>& shift(size_t b) const { return shifts_[b]; }

 private:
  std::vector<int64_t> offsets_;
  std::vector<std::array<double, 3>> shifts_;
  std::vector<std::unique_ptr<ReleaseTree>> trees_;
};

// Which traversal offers the points: ours (the default) or nanoflann's own, which gives the
// same lists (the reference our traversal is tested against).
enum class KPConvTraversal { kOwn, kNanoflann };

// The release's lists of the supports within `radius` of each query (queries of cloud b
// searched among the supports of cloud b; `query_offsets` has one more entry than there are
// clouds): row i holds its first max_neighbors entries (all when max_neighbors <= 0, with k the
// longest list), as indices into the stacked supports, padded with the support count; with
// `with_distances`, the Euclidean distances (square roots of the float32 squared distances),
// padded with +inf. Any thread count gives the same lists.
template <class T>
NeighborLists kpconv_radius_neighbors(const T* queries, const std::vector<int64_t>& query_offsets,
                                      const KPConvTrees& supports, double radius, int64_t max_neighbors,
                                      bool with_distances, int num_threads,
                                      KPConvTraversal traversal = KPConvTraversal::kOwn);

}  // namespace gcnet
