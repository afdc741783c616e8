#pragma once
// nanoflann k-d tree over one cloud of a StackedCloud, plus the result sets our searches need.

#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

#include <nanoflann.hpp>

#include "gcnet/stacked_cloud.hpp"

namespace gcnet {

#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
using SearchParams = nanoflann::SearchParameters;
#else
using SearchParams = nanoflann::SearchParams;
#endif

// Presents a contiguous float xyz array to nanoflann.
struct CloudSlice {
  const float* xyz;
  size_t count;
  size_t kdtree_get_point_count() const { return count; }
  float kdtree_get_pt(size_t i, size_t d) const { return xyz[3 * i + d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const { return false; }
};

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
      : slice_{cloud.point(static_cast<size_t>(cloud.offsets[b])), static_cast<size_t>(cloud.length(b))},
        offset_(cloud.offsets[b]) {
    if (slice_.count == 0) return;
    tree_ = std::make_unique<KDTree>(3, slice_, nanoflann::KDTreeSingleIndexAdaptorParams(leaf_size));
    tree_->buildIndex();
#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
    auto& leaf_order = tree_->vAcc_;
#else
    auto& leaf_order = tree_->vAcc;
#endif
    original_.assign(leaf_order.begin(), leaf_order.end());
    ordered_.resize(3 * slice_.count);
    for (size_t j = 0; j < slice_.count; ++j)
      for (int d = 0; d < 3; ++d) ordered_[3 * j + d] = slice_.xyz[3 * original_[j] + d];
    slice_.xyz = ordered_.data();
    for (size_t j = 0; j < slice_.count; ++j) leaf_order[j] = static_cast<uint32_t>(j);
  }
  size_t size() const { return slice_.count; }
  int64_t offset() const { return offset_; }
  // Offers the result set local indices of the cloud (not tree positions).
  template <class ResultSet>
  void search(ResultSet& result, const float* query) const {
    if (!tree_) return;
    Translated<ResultSet> translated{result, original_.data()};
    tree_->findNeighbors(translated, query, SearchParams());
  }

 private:
  template <class ResultSet>
  struct Translated {
    using DistanceType = float;
    using IndexType = uint32_t;
    ResultSet& inner;
    const uint32_t* original;
    size_t size() const { return inner.size(); }
    bool full() const { return inner.full(); }
    float worstDist() const { return inner.worstDist(); }
    bool addPoint(float d, uint32_t position) { return inner.addPoint(d, original[position]); }
  };

  CloudSlice slice_;
  int64_t offset_;
  std::vector<float> ordered_;
  std::vector<uint32_t> original_;
  std::unique_ptr<KDTree> tree_;
};

// One tree per cloud of a batch, built in parallel across clouds.
using Forest = std::vector<std::unique_ptr<CloudTree>>;
Forest build_forest(const StackedCloud& cloud, int num_threads);

// The `capacity` nearest points within squared radius `max_sq` (inclusive), kept sorted by
// (squared distance, index) so ties resolve the same way whatever order the tree visits them.
// nanoflann only offers a point when its distance is strictly below worstDist(), so worstDist()
// returns the next float above the bound to let equal distances through for the tie-break.
class NearestWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;

  NearestWithinResultSet(uint32_t* indices, float* sq_dists, size_t capacity, float max_sq)
      : indices_(indices), dists_(sq_dists), capacity_(capacity), max_sq_(max_sq) {}

  size_t size() const { return count_; }
  bool full() const { return count_ == capacity_; }
  float worstDist() const {
    const float bound = full() ? dists_[capacity_ - 1] : max_sq_;
    return std::nextafter(bound, std::numeric_limits<float>::infinity());
  }
  bool addPoint(float d, uint32_t index) {
    if (d > max_sq_ || capacity_ == 0) return true;
    if (full() && !before(d, index, dists_[capacity_ - 1], indices_[capacity_ - 1])) return true;
    size_t i = full() ? capacity_ - 1 : count_++;
    for (; i > 0 && before(d, index, dists_[i - 1], indices_[i - 1]); --i) {
      dists_[i] = dists_[i - 1];
      indices_[i] = indices_[i - 1];
    }
    dists_[i] = d;
    indices_[i] = index;
    return true;
  }

 private:
  static bool before(float d, uint32_t i, float d2, uint32_t i2) { return d < d2 || (d == d2 && i < i2); }
  uint32_t* indices_;
  float* dists_;
  size_t capacity_;
  size_t count_ = 0;
  float max_sq_;
};

// Counts the points within squared radius `max_sq` (inclusive).
class CountWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  explicit CountWithinResultSet(float max_sq) : max_sq_(max_sq) {}
  size_t size() const { return count_; }
  bool full() const { return true; }
  float worstDist() const { return std::nextafter(max_sq_, std::numeric_limits<float>::infinity()); }
  bool addPoint(float d, uint32_t) {
    if (d <= max_sq_) ++count_;
    return true;
  }

 private:
  float max_sq_;
  size_t count_ = 0;
};

}  // namespace gcnet
