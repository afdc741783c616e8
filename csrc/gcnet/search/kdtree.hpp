#pragma once
// nanoflann k-d tree over one cloud of a StackedCloud, plus the result sets every search uses
// (the cell grid offers its candidates to the same result sets).

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <vector>

#include <nanoflann.hpp>

#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/candidates.hpp"

namespace gcnet {

#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
using SearchParams = nanoflann::SearchParameters;
#else
using SearchParams = nanoflann::SearchParams;
#endif

// The next float above a non-negative v (std::nextafter is an out-of-line libm call, and
// result sets need this on every accepted point).
inline float next_float_up(float v) {
  if (!(v < std::numeric_limits<float>::infinity())) return v;
  uint32_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  bits = v == 0.0f ? 1u : bits + 1u;
  std::memcpy(&v, &bits, sizeof bits);
  return v;
}

// Forwards a result set's candidates with their index mapped through `map` (e.g. from a
// tree's or grid's internal order back to the cloud's own indices).
template <class ResultSet>
struct IndexMapped {
  using DistanceType = float;
  using IndexType = uint32_t;
  ResultSet& inner;
  const uint32_t* map;
  size_t size() const { return inner.size(); }
  bool full() const { return inner.full(); }
  float worstDist() const { return inner.worstDist(); }
  bool addPoint(float d, uint32_t position) { return inner.addPoint(d, map[position]); }
};

// Presents a contiguous xyz array (3 values a point) to nanoflann; the tree computes its own
// bounding box.
template <class T>
struct XyzRows {
  const T* xyz;
  size_t count;
  size_t kdtree_get_point_count() const { return count; }
  T kdtree_get_pt(size_t i, size_t d) const { return xyz[3 * i + d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const { return false; }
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

using KDTree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, CloudSlice>, CloudSlice, 3,
                                                   uint32_t>;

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

// The `capacity` nearest points within squared radius `max_sq` (inclusive), ordered by
// (squared distance, index) so ties resolve the same way whatever order points are offered in.
// Each candidate is packed into one 64-bit key (the bits of a non-negative float sort like the
// float). Until the list is full candidates are only appended (a radius search that never
// fills it just sorts its few keys once at the end); once full it is kept sorted by insertion,
// so one integer compare rejects most later candidates. worstDist() is the bound a candidate
// must beat; nanoflann offers points strictly below it, so it is the next float above ours.
// Reusable: reset() before each query, finish() before reading the results.
class NearestWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;

  NearestWithinResultSet(size_t capacity, float max_sq) : capacity_(capacity), max_sq_(max_sq), keys_(capacity) {
    reset();
  }

  void reset() {
    count_ = 0;
    bound_ = pack_candidate(max_sq_, std::numeric_limits<uint32_t>::max());
    worst_ = next_float_up(max_sq_);
  }
  size_t size() const { return count_; }
  bool full() const { return count_ == capacity_; }
  float worstDist() const { return worst_; }
  bool addPoint(float d, uint32_t index) {
    const uint64_t key = pack_candidate(d, index);
    if (key > bound_ || capacity_ == 0) return true;
    if (count_ < capacity_) {
      keys_[count_++] = key;
      if (count_ == capacity_) {
        std::sort(keys_.begin(), keys_.end());
        tighten();
      }
      return true;
    }
    size_t i = capacity_ - 1;
    for (; i > 0 && keys_[i - 1] > key; --i) keys_[i] = keys_[i - 1];
    keys_[i] = key;
    tighten();
    return true;
  }
  // Sorts what a search that never filled the list collected.
  void finish() {
    if (count_ < capacity_) std::sort(keys_.begin(), keys_.begin() + count_);
  }
  uint32_t index(size_t j) const { return candidate_index(keys_[j]); }
  float sq_distance(size_t j) const { return candidate_distance(keys_[j]); }

 private:
  void tighten() {
    bound_ = keys_[capacity_ - 1];
    worst_ = next_float_up(candidate_distance(bound_));
  }
  size_t capacity_;
  float max_sq_;
  std::vector<uint64_t> keys_;
  size_t count_ = 0;
  uint64_t bound_ = 0;
  float worst_ = 0;
};

// The same set as NearestWithinResultSet (the `capacity` smallest (distance, index) keys
// within the radius) in no particular order, for consumers that only need the set (PCA
// normals): candidates are appended and cut back by nth_element when the buffer fills,
// which costs less than keeping them sorted. Reusable: reset() before, finish() after.
class NearestSetResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;

  NearestSetResultSet(size_t capacity, float max_sq)
      : capacity_(capacity), max_sq_(max_sq), keys_(2 * capacity + 16) {
    reset();
  }
  void reset() {
    count_ = 0;
    bound_ = pack_candidate(max_sq_, std::numeric_limits<uint32_t>::max());
    worst_ = next_float_up(max_sq_);
  }
  size_t size() const { return std::min(count_, capacity_); }
  bool full() const { return count_ >= capacity_; }
  float worstDist() const { return worst_; }
  bool addPoint(float d, uint32_t index) {
    const uint64_t key = pack_candidate(d, index);
    if (key > bound_ || capacity_ == 0) return true;
    keys_[count_++] = key;
    if (count_ == capacity_) {
      // The largest of the first `capacity` keys already bounds the answer: tightening now
      // keeps far candidates out long before the buffer would fill.
      bound_ = *std::max_element(keys_.begin(), keys_.begin() + static_cast<std::ptrdiff_t>(capacity_));
      worst_ = next_float_up(candidate_distance(bound_));
    } else if (count_ == keys_.size()) {
      cut();
    }
    return true;
  }
  void finish() {
    if (count_ > capacity_) cut();
  }
  uint32_t index(size_t j) const { return candidate_index(keys_[j]); }
  float sq_distance(size_t j) const { return candidate_distance(keys_[j]); }

 private:
  void cut() {
    std::nth_element(keys_.begin(), keys_.begin() + static_cast<std::ptrdiff_t>(capacity_ - 1),
                     keys_.begin() + static_cast<std::ptrdiff_t>(count_));
    count_ = capacity_;
    bound_ = keys_[capacity_ - 1];
    worst_ = next_float_up(candidate_distance(bound_));
  }
  size_t capacity_;
  float max_sq_;
  std::vector<uint64_t> keys_;
  size_t count_ = 0;
  uint64_t bound_ = 0;
  float worst_ = 0;
};

// Counts the points within squared radius `max_sq` (inclusive).
class CountWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  explicit CountWithinResultSet(float max_sq) : max_sq_(max_sq), worst_(next_float_up(max_sq)) {}
  size_t size() const { return count_; }
  bool full() const { return true; }
  float worstDist() const { return worst_; }
  bool addPoint(float d, uint32_t) {
    if (d <= max_sq_) ++count_;
    return true;
  }

 private:
  float max_sq_;
  float worst_;
  size_t count_ = 0;
};

}  // namespace gcnet
