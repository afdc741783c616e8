#pragma once
// nanoflann k-d tree over one cloud of a StackedCloud (searches hand it a result set of
// result_sets.hpp, as they hand one to the cell grid).

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include <nanoflann.hpp>

#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/result_sets.hpp"

namespace gcnet {

#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
using SearchParams = nanoflann::SearchParameters;
#else
using SearchParams = nanoflann::SearchParams;
#endif

// Presents a contiguous xyz array (3 values a point) to nanoflann; the tree computes its own
// bounding box.
template <class T>
struct XyzRows {
  const T* xyz;
  size_t count;
  size_t kdtree_get_point_count() const { return count; }
  T kdtree_get_pt(size_t i, size_t d) const { return xyz[3 * i + d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const {
    return false;
  }
};
using CloudSlice = XyzRows<float>;

// Builds a freshly constructed nanoflann tree unless its constructor already did (nanoflann 1.4
// and later build there; older versions on request only): building twice doubled the cost.
template <class Tree>
void ensure_built(Tree& tree) {
#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
  if (!tree.root_node_) tree.buildIndex();
#else
  if (!tree.root_node) tree.buildIndex();
#endif
}

// Copies the points of a built nanoflann tree into its leaf order (`ordered`, 3 per point) and
// renumbers the tree to match, so a leaf scan reads memory in sequence instead of jumping
// through the index array; `original[j]` is the caller's index of leaf position j. The tree
// offers the same points in the same order, only named by position: point its dataset at
// `ordered` and map what it reports through `original`.
template <class Tree, class T>
void adopt_leaf_order(Tree& tree, const T* xyz, size_t count, std::vector<T>& ordered,
                      std::vector<uint32_t>& original) {
#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
  auto& leaf_order = tree.vAcc_;
#else
  auto& leaf_order = tree.vAcc;
#endif
  original.assign(leaf_order.begin(), leaf_order.end());
  ordered.resize(3 * count);
  for (size_t j = 0; j < count; ++j)
    for (int d = 0; d < 3; ++d) ordered[3 * j + d] = xyz[3 * original[j] + d];
  for (size_t j = 0; j < count; ++j) leaf_order[j] = static_cast<uint32_t>(j);
}

using KDTree =
    nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, CloudSlice>, CloudSlice, 3, uint32_t>;

// A k-d tree over one cloud of a StackedCloud. After the build the points are copied into the
// tree's leaf order, so a leaf scan reads memory sequentially instead of jumping through the
// index array; results are translated back to the cloud's own (local) indices.
class CloudTree {
 public:
  // nanoflann keeps a reference to slice_, so a tree must never move: hold it by pointer.
  CloudTree(const CloudTree&) = delete;
  CloudTree& operator=(const CloudTree&) = delete;
  CloudTree(const StackedCloud& cloud, size_t b, size_t leaf_size = 16)
      : CloudTree(cloud.point(static_cast<size_t>(cloud.offsets[b])), static_cast<size_t>(cloud.length(b)),
                  cloud.offsets[b], leaf_size) {}
  // A tree over `count` points at `xyz`; results are indices into that array.
  CloudTree(const float* xyz, size_t count, int64_t offset, size_t leaf_size = 16)
      : slice_{xyz, count}, offset_(offset) {
    if (slice_.count == 0) return;
    tree_ = std::make_unique<KDTree>(3, slice_, nanoflann::KDTreeSingleIndexAdaptorParams(leaf_size));
    ensure_built(*tree_);
    adopt_leaf_order(*tree_, slice_.xyz, slice_.count, ordered_, original_);
    slice_.xyz = ordered_.data();
  }
  size_t size() const { return slice_.count; }
  int64_t offset() const { return offset_; }
  // Offers the result set local indices of the cloud (not tree positions).
  template <class ResultSet>
  void search(ResultSet& result, const float* query) const {
    if (!tree_) return;
    IndexMapped<ResultSet> translated{result, original_.data()};
    tree_->findNeighbors(translated, query, SearchParams());
  }

 private:
  CloudSlice slice_;
  int64_t offset_;
  std::vector<float> ordered_;
  std::vector<uint32_t> original_;
  std::unique_ptr<KDTree> tree_;
};

using Forest = std::vector<std::unique_ptr<CloudTree>>;  // one tree per cloud of a batch

}  // namespace gcnet
