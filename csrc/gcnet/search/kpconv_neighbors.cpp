#include "gcnet/search/kpconv_neighbors.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <utility>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/core/uninitialized.hpp"
#include "gcnet/search/candidates.hpp"

namespace gcnet {
namespace {

// The release's tree parameter (KDTreeSingleIndexAdaptorParams(10 /* max leaf */)).
constexpr size_t kReleaseLeafSize = 10;

// Fewer points than this and a second thread costs more to wake than it saves.
constexpr int64_t kParallelPoints = 4096;

// Queries sampled per cloud to estimate an unbounded search's row width before the search.
constexpr int64_t kSampledQueries = 256;

// nanoflann's members, as named before and after its 1.5 renaming.
template <class Tree>
auto& root_node_of(Tree& tree) {
#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
  return tree.root_node_;
#else
  return tree.root_node;
#endif
}
template <class Tree>
const auto& root_bbox_of(const Tree& tree) {
#if defined(NANOFLANN_VERSION) && NANOFLANN_VERSION >= 0x150
  return tree.root_bbox_;
#else
  return tree.root_bbox;
#endif
}

// nanoflann's L2_Simple_Adaptor::evalMetric: result = 0, then result += diff * diff for each
// dimension in order, diff = query - point, all in float32.
inline float release_sq_distance(const float* q, float x, float y, float z) {
  float result = 0;
  const float dx = q[0] - x, dy = q[1] - y, dz = q[2] - z;
  result += dx * dx;
  result += dy * dy;
  result += dz * dz;
  return result;
}

// nanoflann's RadiusResultSet: every offered point strictly within the squared radius, as
// (leaf position, squared distance) in the order the tree offers them; prefix() then gives the
// head of the list radiusSearch's sort makes of them.
class OfferedWithin {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  explicit OfferedWithin(float max_sq) : max_sq_(max_sq) { grow(64); }
  void reset() { n_ = 0; }
  size_t size() const { return n_; }
  bool full() const { return true; }
  float worstDist() const { return max_sq_; }
  bool addPoint(float d, uint32_t position) {  // nanoflann's way in
    if (d < max_sq_) {
      if (n_ == position_.size()) grow(2 * n_);
      position_[n_] = position;
      sq_[n_++] = d;
    }
    return true;
  }
  // Our traversal's way in: a whole leaf, appended without branches.
  void offer(const float* d, uint32_t first, uint32_t m, float worst) {
    if (n_ + m > position_.size()) grow(2 * (n_ + m));
    for (uint32_t j = 0; j < m; ++j) {
      position_[n_] = first + j;
      sq_[n_] = d[j];
      n_ += d[j] < worst;
    }
  }

  // The first `keep` entries (at most size()) of radiusSearch's sorted list: std::sort of the
  // offered list by distance alone (nanoflann's IndexDist_Sorter), into position / sq; returns
  // the count. std::sort is not stable, so equal distances end in the order its introsort
  // leaves them in, and running it is only needed where that can show: whatever the
  // algorithm, if no other point shares the distance of any of the `keep` nearest (a tie
  // across the cut included), those points fill the head in distance order. A list longer
  // than libstdc++'s insertion-sort threshold (shorter ones are cheap to sort anyway) is first
  // ranked by counting, without branches; only where a tie reaches the head (on a millimetre
  // lattice, about half the lists of a voxelised fragment) does std::sort itself run.
  size_t prefix(size_t keep, uint32_t* position, float* sq) {
    keep = std::min(keep, n_);
    if (keep == 0) return 0;
    if (n_ > kInsertionSortMax && n_ <= kRankMax) {
      const float* __restrict d = sq_.data();
      bool distinct = true;
      for (size_t i = 0; i < n_; ++i) {
        const float di = d[i];
        uint32_t below = 0, equal = 0;
        for (size_t j = 0; j < n_; ++j) {  // vectorised
          below += d[j] < di;
          equal += d[j] == di;
        }
        rank_[i] = below;
        distinct &= below >= keep || equal == 1;  // in the head: alone at its distance
      }
      if (distinct) {
        for (size_t i = 0; i < n_; ++i)
          if (rank_[i] < keep) {
            position[rank_[i]] = position_[i];
            sq[rank_[i]] = d[i];
          }
        return keep;
      }
    }
    pairs_.resize(n_);
    for (size_t j = 0; j < n_; ++j) pairs_[j] = {position_[j], sq_[j]};
    using Entry = std::pair<uint32_t, float>;
    std::sort(pairs_.begin(), pairs_.end(), [](const Entry& a, const Entry& b) { return a.second < b.second; });
    for (size_t j = 0; j < keep; ++j) {
      position[j] = pairs_[j].first;
      sq[j] = pairs_[j].second;
    }
    return keep;
  }

 private:
  // libstdc++'s std::sort leaves ranges of up to this many elements to its insertion sort.
  static constexpr size_t kInsertionSortMax = 16;
  // Longer lists go straight to std::sort (ranking by counting is quadratic).
  static constexpr size_t kRankMax = 256;
  void grow(size_t capacity) {
    position_.resize(capacity);
    sq_.resize(capacity);
    rank_.resize(capacity);
  }
  float max_sq_;
  size_t n_ = 0;
  std::vector<uint32_t> position_;
  std::vector<float> sq_;
  std::vector<uint32_t> rank_;
  std::vector<std::pair<uint32_t, float>> pairs_;
};

// The two nearest offered points strictly within the squared radius (pruning the search by the
// second one's distance once there are two): what a list's first entry needs, see
// kpconv_radius_neighbors.
class TwoNearestWithin {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  explicit TwoNearestWithin(float max_sq) : max_sq_(max_sq) { reset(); }
  void reset() {
    count_ = 0;
    d_[0] = d_[1] = max_sq_;
  }
  size_t size() const { return count_; }
  bool full() const { return count_ == 2; }
  float worstDist() const { return d_[1]; }
  bool addPoint(float d, uint32_t position) {
    if (!(d < d_[1])) return true;
    if (d < d_[0]) {
      d_[1] = d_[0];
      d_[0] = d;
      position_ = position;
    } else {
      d_[1] = d;
    }
    count_ = std::min<size_t>(count_ + 1, 2);
    return true;
  }
  void offer(const float* d, uint32_t first, uint32_t m, float) {
    for (uint32_t j = 0; j < m; ++j) addPoint(d[j], first + j);
  }
  float nearest_sq() const { return d_[0]; }
  float second_sq() const { return d_[1]; }
  uint32_t nearest() const { return position_; }

 private:
  float max_sq_;
  float d_[2];
  uint32_t position_ = 0;
  size_t count_ = 0;
};

// A first entry found by TwoNearestWithin is the release's when the second nearest is farther
// by this relative margin: far more than the float32 rounding of nanoflann's pruning bounds
// (a few units in the last place per tree level), so no point the release's search would see
// can lie nearer or tie.
constexpr float kDistinctNearest = 1e-4f;

// The move of a cloud into a frame where float32 keeps its distances: none unless it reaches
// farther than kKPConvOwnFrameRadii radii from the origin, else a whole number of radii
// towards its middle.
std::array<double, 3> frame_shift(const Bounds& bounds, double radius) {
  std::array<double, 3> shift{0, 0, 0};
  double magnitude = 0;
  for (int d = 0; d < 3; ++d) magnitude = std::max({magnitude, std::fabs(bounds.lo[d]), std::fabs(bounds.hi[d])});
  if (magnitude > kKPConvOwnFrameRadii * radius)
    for (int d = 0; d < 3; ++d) shift[d] = radius * std::nearbyint(0.5 * (bounds.lo[d] + bounds.hi[d]) / radius);
  return shift;
}

// The float32 point the release would search with: the caller's coordinate (moved by `shift`,
// zero for every cloud within reach of float32) rounded to float.
template <class T>
inline void to_search_frame(const T* p, const std::array<double, 3>& shift, float* out) {
  for (int d = 0; d < 3; ++d) out[d] = static_cast<float>(static_cast<double>(p[d]) - shift[d]);
}

}  // namespace

ReleaseTree::ReleaseTree(const float* xyz, size_t count) : count_(count), slice_{xyz, count} {
  if (count == 0) return;
  tree_ = std::make_unique<KDTree>(3, slice_, nanoflann::KDTreeSingleIndexAdaptorParams(kReleaseLeafSize));
  ensure_built(*tree_);
  adopt_leaf_order(*tree_, xyz, count, ordered_, original_);
  slice_.xyz = ordered_.data();
  x_.resize(count);
  y_.resize(count);
  z_.resize(count);
  for (size_t j = 0; j < count; ++j) {
    x_[j] = ordered_[3 * j];
    y_[j] = ordered_[3 * j + 1];
    z_[j] = ordered_[3 * j + 2];
  }
}

ReleaseTree::~ReleaseTree() = default;

template <class Sink>
void ReleaseTree::nanoflann_visit(const float* query, Sink& sink) const {
  if (tree_) tree_->findNeighbors(sink, query, SearchParams());
}

// nanoflann's findNeighbors + searchLevel, without recursion: a branch not taken first waits
// on a stack with the bound nanoflann would give it (mindistsq + cut_dist - dst, and dists with
// its dimension replaced), and is taken, as nanoflann takes it once the nearer branch is done,
// when that bound (times epsError, 1 for an exact search) is at most the sink's worstDist().
// Last in, first out is nanoflann's depth-first order.
template <class Sink>
void ReleaseTree::visit(const float* q, Sink& sink) const {
  if (!tree_) return;
  using Node = typename KDTree::Node;
  struct Pending {
    const Node* node;
    float mindistsq;
    float dists[3];
  };
  // The stack, in a local array unless the tree is unusually deep. Entries are written in
  // place: building one aside and copying it in costs a store-forwarding stall per branch.
  constexpr size_t kLocalDepth = 64;
  Pending local[kLocalDepth];
  std::vector<Pending> deep;
  Pending* stack = local;
  size_t capacity = kLocalDepth, top = 0;
  auto push = [&]() -> Pending& {
    if (top == capacity) {
      if (stack == local) deep.assign(local, local + top);
      deep.resize(2 * capacity);
      stack = deep.data();
      capacity = deep.size();
    }
    return stack[top++];
  };

  // computeInitialDistances
  const auto& bbox = root_bbox_of(*tree_);
  Pending at{root_node_of(*tree_), 0.0f, {0.0f, 0.0f, 0.0f}};
  for (int i = 0; i < 3; ++i) {
    if (q[i] < bbox[i].low) {
      at.dists[i] = (q[i] - bbox[i].low) * (q[i] - bbox[i].low);
      at.mindistsq += at.dists[i];
    }
    if (q[i] > bbox[i].high) {
      at.dists[i] = (q[i] - bbox[i].high) * (q[i] - bbox[i].high);
      at.mindistsq += at.dists[i];
    }
  }
  float d2[kReleaseLeafSize];
  for (;;) {
    const Node* node = at.node;
    while (node->child1 != nullptr || node->child2 != nullptr) {
      const int idx = static_cast<int>(node->node_type.sub.divfeat);
      const float val = q[idx];
      const float diff1 = val - node->node_type.sub.divlow;
      const float diff2 = val - node->node_type.sub.divhigh;
      const Node* best;
      const Node* other;
      float cut_dist;
      if ((diff1 + diff2) < 0) {
        best = node->child1;
        other = node->child2;
        cut_dist = (val - node->node_type.sub.divhigh) * (val - node->node_type.sub.divhigh);
      } else {
        best = node->child2;
        other = node->child1;
        cut_dist = (val - node->node_type.sub.divlow) * (val - node->node_type.sub.divlow);
      }
      Pending& later = push();
      later.node = other;
      later.mindistsq = at.mindistsq + cut_dist - at.dists[idx];
      for (int d = 0; d < 3; ++d) later.dists[d] = at.dists[d];
      later.dists[idx] = cut_dist;
      node = best;
    }
    // A leaf (at most the leaf size of points): its points in leaf order, against the bound as
    // it stands on entry.
    const uint32_t left = static_cast<uint32_t>(node->node_type.lr.left);
    const uint32_t right = static_cast<uint32_t>(node->node_type.lr.right);
    const float worst = sink.worstDist();
    for (uint32_t first = left; first < right; first += kReleaseLeafSize) {
      const uint32_t m = std::min<uint32_t>(right - first, kReleaseLeafSize);
      for (uint32_t j = 0; j < m; ++j) d2[j] = release_sq_distance(q, x_[first + j], y_[first + j], z_[first + j]);
      sink.offer(d2, first, m, worst);
    }
    // The next branch nanoflann takes.
    for (;;) {
      if (top == 0) return;
      const Pending& next = stack[--top];
      if (next.mindistsq * 1.0f <= sink.worstDist()) {  // epsError = 1 + eps, eps = 0
        at = next;
        break;
      }
    }
  }
}

template <class T>
KPConvTrees::KPConvTrees(const T* supports, const std::vector<int64_t>& offsets, double radius, int num_threads)
    : offsets_(offsets) {
  require(std::isfinite(radius) && radius > 0, "radius must be a positive finite number");
  require(!offsets.empty(), "internal error: supports need offsets");
  require(offsets.back() < static_cast<int64_t>(std::numeric_limits<int32_t>::max()),
          "supports: at most 2^31 - 2 points (int32 neighbour indices)");
  const size_t num_clouds = offsets.size() - 1;
  shifts_.resize(num_clouds);
  trees_.resize(num_clouds);
  std::vector<UninitVector<float>> local(num_clouds);
  for (size_t b = 0; b < num_clouds; ++b) {
    const int64_t begin = offsets[b], n = offsets[b + 1] - begin;
    if (n == 0) continue;
    const int threads = n < kParallelPoints ? 1 : num_threads;
    const Bounds bounds = bounds_of(supports, begin, offsets[b + 1], threads);
    require(bounds.finite, "supports contains NaN or infinite coordinates");
    shifts_[b] = frame_shift(bounds, radius);
    require_float32_extent(bounds, shifts_[b].data(), "supports");
    local[b] = UninitVector<float>(static_cast<size_t>(3 * n));
    float* out = local[b].data();
#pragma omp parallel for num_threads(threads) schedule(static)
    for (int64_t i = 0; i < n; ++i) to_search_frame(supports + 3 * (begin + i), shifts_[b], out + 3 * i);
  }
  // nanoflann builds a tree on one thread: the clouds' trees side by side.
  ParallelErrors errors;
  const int64_t clouds = static_cast<int64_t>(num_clouds);
#pragma omp parallel for num_threads(std::max(1, std::min<int>(num_threads, static_cast<int>(num_clouds)))) \
    schedule(dynamic, 1)
  for (int64_t b = 0; b < clouds; ++b) {
    const size_t n = static_cast<size_t>(offsets[b + 1] - offsets[b]);
    if (n > 0) errors.run([&] { trees_[b] = std::make_unique<ReleaseTree>(local[b].data(), n); });
  }
  errors.rethrow();
}

template <class T>
NeighborLists kpconv_radius_neighbors(const T* queries, const std::vector<int64_t>& query_offsets,
                                      const KPConvTrees& supports, double radius, int64_t max_neighbors,
                                      bool with_distances, int num_threads, KPConvTraversal traversal) {
  require_radius(radius, "radius");
  require(query_offsets.size() == supports.offsets().size(),
          "query_lengths and support_lengths must describe the same number of clouds (" +
              std::to_string(query_offsets.size() - 1) + " vs " + std::to_string(supports.num_clouds()) + ")");
  // As the release: the radius arrives as a float, and is squared in float.
  const float radius_f = static_cast<float>(radius);
  const float max_sq = radius_f * radius_f;
  const size_t num_queries = static_cast<size_t>(query_offsets.back());
  const int32_t pad = static_cast<int32_t>(supports.size());

  for (size_t b = 0; b < supports.num_clouds(); ++b) {
    const int64_t begin = query_offsets[b], end = query_offsets[b + 1];
    require(begin <= end, "internal error: query offsets must not decrease");
    if (begin == end) continue;
    const Bounds bounds = bounds_of(queries, begin, end, end - begin < kParallelPoints ? 1 : num_threads);
    require(bounds.finite, "queries contains NaN or infinite coordinates");
    if (supports.tree(b)) require_float32_extent(bounds, supports.shift(b).data(), "queries");
  }

  size_t k = max_neighbors > 0 ? static_cast<size_t>(max_neighbors) : 0;  // columns; the longest list when 0
  // No list is longer than its cloud: the scratch of a huge max_neighbors stays that short.
  int64_t longest_supports = 0;
  for (size_t b = 0; b < supports.num_clouds(); ++b)
    longest_supports = std::max(longest_supports, supports.offsets()[b + 1] - supports.offsets()[b]);
  // Set again once an unbounded search knows k (for_each_query reads it when it runs).
  size_t scratch = std::max<size_t>(std::min(k, static_cast<size_t>(longest_supports)), 1);

  // One query's search into `sink`: the points it finds, as leaf positions of cloud b's tree.
  auto search = [&](size_t b, int64_t i, auto& sink) {
    float q[3];
    to_search_frame(queries + 3 * i, supports.shift(b), q);
    sink.reset();
    if (traversal == KPConvTraversal::kOwn)
      supports.tree(b)->visit(q, sink);
    else
      supports.tree(b)->nanoflann_visit(q, sink);
  };
  // body(b, i, scratch) for every query i of every cloud b that has supports.
  auto for_each_query = [&](auto&& body) {
    for (size_t b = 0; b < supports.num_clouds(); ++b) {
      if (!supports.tree(b)) continue;
      const int64_t begin = query_offsets[b], end = query_offsets[b + 1];
      const int threads = end - begin < kParallelPoints ? 1 : num_threads;
      ParallelErrors errors;
#pragma omp parallel num_threads(threads)
      {
        std::optional<OfferedWithin> result;
        std::optional<TwoNearestWithin> two;
        std::vector<uint32_t> position;
        std::vector<float> sq;
        errors.run([&] {
          result.emplace(max_sq);
          two.emplace(max_sq);
          position.resize(scratch);
          sq.resize(scratch);
        });
#pragma omp for schedule(dynamic, 256)
        for (int64_t i = begin; i < end; ++i)
          errors.run([&] { body(b, i, *result, *two, position.data(), sq.data()); });
      }
      errors.rethrow();
    }
  };

  if (max_neighbors <= 0) {
    // A sample of the queries of each large cloud first, so a radius that takes in whole
    // clouds fails before the full search (which only allocates per thread: the sample saves
    // time, not memory, and small clouds need none).
    size_t sampled = 0;
    OfferedWithin probe(max_sq);
    for (size_t b = 0; b < supports.num_clouds(); ++b) {
      if (!supports.tree(b)) continue;
      const int64_t begin = query_offsets[b], end = query_offsets[b + 1];
      if (end - begin < 4 * kSampledQueries) continue;
      const int64_t step = (end - begin) / kSampledQueries;
      for (int64_t i = begin; i < end; i += step) {
        search(b, i, probe);
        sampled = std::max(sampled, probe.size());
      }
    }
    require_neighbor_lists_fit(num_queries, max_neighbors, sampled, with_distances, radius, true);
    std::vector<size_t> longest(num_queries, 0);
    for_each_query([&](size_t b, int64_t i, OfferedWithin& result, TwoNearestWithin&, uint32_t*, float*) {
      search(b, i, result);
      longest[static_cast<size_t>(i)] = result.size();
    });
    for (size_t count : longest) k = std::max(k, count);
  }
  require_neighbor_lists_fit(num_queries, max_neighbors, k, with_distances, radius, false);
  scratch = std::max<size_t>(std::min(k, static_cast<size_t>(longest_supports)), 1);
  NeighborLists out;
  out.k = k;
  out.indices.assign(checked_product(num_queries, k, "neighbour lists"), pad);
  if (with_distances) out.distances.assign(num_queries * k, std::numeric_limits<float>::infinity());
  if (k == 0) return out;

  if (k == 1) {
    // Only the first entry: the nearest point, when it is clearly nearer than the second. The
    // two-nearest search visits a subset of the leaves the radius search visits (its bound is
    // never above the radius), so the point it finds is in the release's list, and any point
    // it pruned lies farther than its second; the release's sort puts that unique nearest
    // first. Near-ties fall back to the release's full search and sort. (A single point found
    // needs no check: the bound stayed at the radius, so both searches visited alike.)
    for_each_query([&](size_t b, int64_t i, OfferedWithin& result, TwoNearestWithin& two, uint32_t*, float*) {
      search(b, i, two);
      if (two.size() == 0) return;
      uint32_t nearest = two.nearest();
      float nearest_sq = two.nearest_sq();
      if (two.size() == 2 && !(two.second_sq() > two.nearest_sq() * (1.0f + kDistinctNearest))) {
        search(b, i, result);
        result.prefix(1, &nearest, &nearest_sq);
      }
      out.indices[static_cast<size_t>(i)] =
          static_cast<int32_t>(supports.tree(b)->original(nearest) + supports.offsets()[b]);
      if (with_distances) out.distances[static_cast<size_t>(i)] = std::sqrt(nearest_sq);
    });
    return out;
  }

  for_each_query([&](size_t b, int64_t i, OfferedWithin& result, TwoNearestWithin&, uint32_t* position, float* sq) {
    search(b, i, result);
    const size_t count = result.prefix(k, position, sq);
    const ReleaseTree& tree = *supports.tree(b);
    const int64_t offset = supports.offsets()[b];
    int32_t* row = out.indices.data() + static_cast<size_t>(i) * k;
    for (size_t j = 0; j < count; ++j) row[j] = static_cast<int32_t>(tree.original(position[j]) + offset);
    if (with_distances) {
      float* drow = out.distances.data() + static_cast<size_t>(i) * k;
      for (size_t j = 0; j < count; ++j) drow[j] = std::sqrt(sq[j]);
    }
  });
  return out;
}

template KPConvTrees::KPConvTrees(const float*, const std::vector<int64_t>&, double, int);
template KPConvTrees::KPConvTrees(const double*, const std::vector<int64_t>&, double, int);
template NeighborLists kpconv_radius_neighbors<float>(const float*, const std::vector<int64_t>&, const KPConvTrees&,
                                                      double, int64_t, bool, int, KPConvTraversal);
template NeighborLists kpconv_radius_neighbors<double>(const double*, const std::vector<int64_t>&, const KPConvTrees&,
                                                       double, int64_t, bool, int, KPConvTraversal);

}  // namespace gcnet
