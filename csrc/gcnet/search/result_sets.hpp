#pragma once
// The result sets every neighbour search offers its candidates to, whichever index (cell grid,
// k-d tree) produces them: nanoflann's protocol (worstDist() bounds what a set still accepts,
// addPoint(squared distance, index) offers one candidate), candidates kept as the 64-bit
// (squared distance, index) keys of candidates.hpp so that ties resolve by index whatever
// order points are offered in.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

#include "gcnet/search/candidates.hpp"

namespace gcnet {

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

// Result sets that take a scanned run of candidates at once, add_run(sq, indices, count),
// rather than point by point (those that keep most of what they are offered).
template <class R, class = void>
struct TakesRuns : std::false_type {};
template <class R>
struct TakesRuns<R, std::void_t<decltype(&R::add_run)>> : std::true_type {};

// What the two capped result sets share: a buffer of candidate keys, the largest key that may
// still enter (bound_: at first any point within the radius, then the capacity-th nearest so
// far), and the nanoflann bound derived from it. worstDist() is the distance a candidate must
// beat; nanoflann offers points strictly below it, so it is the next float above the bound's.
class CappedKeys {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;

  void reset() {
    count_ = 0;
    bound_ = pack_candidate(max_sq_, std::numeric_limits<uint32_t>::max());
    worst_ = next_float_up(max_sq_);
  }
  float worstDist() const { return worst_; }
  uint32_t index(size_t j) const { return candidate_index(keys_[j]); }
  float sq_distance(size_t j) const { return candidate_distance(keys_[j]); }

 protected:
  // `room`: the buffer's length, at least `capacity`.
  CappedKeys(size_t capacity, float max_sq, size_t room) : capacity_(capacity), max_sq_(max_sq), keys_(room) {
    reset();
  }
  // From now on only keys up to `key` may enter.
  void bound_by(uint64_t key) {
    bound_ = key;
    worst_ = next_float_up(candidate_distance(key));
  }
  size_t capacity_;
  float max_sq_;
  std::vector<uint64_t> keys_;
  size_t count_ = 0;
  uint64_t bound_ = 0;
  float worst_ = 0;
};

// The `capacity` nearest points within squared radius `max_sq` (inclusive), ordered by
// (squared distance, index) so ties resolve the same way whatever order points are offered in.
// Each candidate is packed into one 64-bit key (the bits of a non-negative float sort like the
// float). Until the list is full candidates are only appended (a radius search that never
// fills it just sorts its few keys once at the end); once full it is kept sorted by insertion,
// so one integer compare rejects most later candidates.
// Reusable: reset() before each query, finish() before reading the results.
class NearestWithinResultSet : public CappedKeys {
 public:
  NearestWithinResultSet(size_t capacity, float max_sq) : CappedKeys(capacity, max_sq, capacity) {}

  size_t size() const { return count_; }
  bool full() const { return count_ == capacity_; }
  bool addPoint(float d, uint32_t index) {
    const uint64_t key = pack_candidate(d, index);
    if (key > bound_ || capacity_ == 0) return true;
    if (count_ < capacity_) {
      keys_[count_++] = key;
      if (count_ == capacity_) {
        std::sort(keys_.begin(), keys_.end());
        bound_by(keys_[capacity_ - 1]);
      }
      return true;
    }
    size_t i = capacity_ - 1;
    for (; i > 0 && keys_[i - 1] > key; --i) keys_[i] = keys_[i - 1];
    keys_[i] = key;
    bound_by(keys_[capacity_ - 1]);
    return true;
  }
  // Sorts what a search that never filled the list collected.
  void finish() {
    if (count_ < capacity_) std::sort(keys_.begin(), keys_.begin() + count_);
  }
};

// The same set as NearestWithinResultSet (the `capacity` smallest (distance, index) keys
// within the radius) in no particular order, for consumers that only need the set (PCA
// normals): candidates are appended and cut back by nth_element when the buffer fills,
// which costs less than keeping them sorted. Reusable: reset() before, finish() after.
class NearestSetResultSet : public CappedKeys {
 public:
  NearestSetResultSet(size_t capacity, float max_sq) : CappedKeys(capacity, max_sq, 2 * capacity + 16) {}

  size_t size() const { return std::min(count_, capacity_); }
  bool full() const { return count_ >= capacity_; }
  bool addPoint(float d, uint32_t index) {
    const uint64_t key = pack_candidate(d, index);
    if (key > bound_ || capacity_ == 0) return true;
    keys_[count_++] = key;
    if (count_ == capacity_) {
      // The largest of the first `capacity` keys already bounds the answer: tightening now
      // keeps far candidates out long before the buffer would fill.
      bound_by(*std::max_element(keys_.begin(), keys_.begin() + static_cast<std::ptrdiff_t>(capacity_)));
    } else if (count_ == keys_.size()) {
      cut();
    }
    return true;
  }
  void finish() {
    if (count_ > capacity_) cut();
  }

 private:
  void cut() {
    std::nth_element(keys_.begin(), keys_.begin() + static_cast<std::ptrdiff_t>(capacity_ - 1),
                     keys_.begin() + static_cast<std::ptrdiff_t>(count_));
    count_ = capacity_;
    bound_by(keys_[capacity_ - 1]);
  }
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

// Every point within squared radius `max_sq` (inclusive), as keys written into `out` from its
// start, in no order (an unbounded search needs none: FPFH sums over the whole neighbourhood).
// Grid runs arrive whole and are compacted without branches; finish() trims `out` to the
// points found. One query per set.
class CollectWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  CollectWithinResultSet(std::vector<uint64_t>& out, float max_sq)
      : out_(out), max_sq_(max_sq), worst_(next_float_up(max_sq)) {}
  size_t size() const { return size_; }
  bool full() const { return true; }
  float worstDist() const { return worst_; }
  bool addPoint(float d, uint32_t index) {
    if (d <= max_sq_) {
      make_room(1);
      out_[size_++] = pack_candidate(d, index);
    }
    return true;
  }
  void add_run(const float* sq, const uint32_t* index, size_t count) {
    make_room(count);
    size_ += pack_within(sq, index, count, max_sq_, out_.data() + size_);
  }
  void finish() { out_.resize(size_); }

 private:
  void make_room(size_t count) {
    const size_t needed = size_ + count + kCompactSlack;
    if (out_.size() < needed) out_.resize(std::max(2 * out_.size(), needed));
  }
  std::vector<uint64_t>& out_;
  size_t size_ = 0;
  float max_sq_;
  float worst_;
};

}  // namespace gcnet
