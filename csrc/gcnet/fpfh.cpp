#include "gcnet/fpfh.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>

#include "gcnet/errors.hpp"
#include "gcnet/neighbors.hpp"

namespace gcnet {
namespace {

constexpr int kBins = 11;
constexpr int kDims = 3 * kBins;
constexpr float kPi = 3.14159265358979323846f;

// A neighbour as pack_candidate(squared distance, index).
using Neighbor = uint64_t;

// Collects every point within the radius, unsorted (the unbounded case needs no order). Grid
// runs arrive whole and are compacted without branches; finish() trims the list.
class CollectWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  CollectWithinResultSet(std::vector<Neighbor>& out, float max_sq)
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
  std::vector<Neighbor>& out_;
  size_t size_ = 0;
  float max_sq_;
  float worst_;
};

// The neighbours of a point within the largest radius; with a cap, the nearest `cap`, sorted.
class NeighborhoodSearch {
 public:
  NeighborhoodSearch(const SearchIndex& index, double radius, size_t cap)
      : index_(index), max_sq_(static_cast<float>(radius * radius)), cap_(cap) {}
  void operator()(const float* query, std::vector<Neighbor>& out) const {
    if (cap_ == 0) {
      CollectWithinResultSet result(out, max_sq_);
      index_.with_cloud(0, [&](const auto& i) { i.search(result, query); });
      result.finish();
      return;
    }
    NearestWithinResultSet result(cap_, max_sq_);
    index_.with_cloud(0, [&](const auto& i) { i.search(result, query); });
    result.finish();
    out.resize(result.size());
    for (size_t j = 0; j < result.size(); ++j) out[j] = pack_candidate(result.sq_distance(j), result.index(j));
  }

 private:
  const SearchIndex& index_;
  float max_sq_;
  size_t cap_;
};

// Neighbour lists kept between the passes that need the same neighbourhood, up to a budget
// (beyond it a point is searched again). Each point is written by one thread at a time.
class NeighborhoodCache {
 public:
  explicit NeighborhoodCache(size_t n, size_t budget = size_t{16} << 20) : lists_(n), kept_(n), budget_(budget) {
    for (auto& flag : kept_) flag.store(0, std::memory_order_relaxed);
  }

  // Takes `nbrs` (left empty, with room for as many) as point i's list, unless it already has
  // one or the budget is spent.
  void offer(size_t i, std::vector<Neighbor>& nbrs) {
    if (kept_[i].load(std::memory_order_relaxed)) return;
    if (used_.fetch_add(nbrs.size(), std::memory_order_relaxed) + nbrs.size() > budget_) return;
    const size_t room = nbrs.size();
    lists_[i].swap(nbrs);
    nbrs.clear();
    nbrs.reserve(room);
    kept_[i].store(1, std::memory_order_release);
  }

  // Point i's list: the kept one, or a fresh search into `scratch`.
  template <class Search>
  const std::vector<Neighbor>& get(size_t i, const Search& search, const float* pts,
                                   std::vector<Neighbor>& scratch) const {
    if (kept_[i].load(std::memory_order_acquire)) return lists_[i];
    search(pts + 3 * i, scratch);
    return scratch;
  }

 private:
  std::vector<std::vector<Neighbor>> lists_;
  std::vector<std::atomic<uint8_t>> kept_;
  std::atomic<size_t> used_{0};
  size_t budget_;
};

// atan2 to about 1e-5 rad (a bin is 0.57 rad wide), several times faster than libm's:
// reduce to atan on [0, 1], approximate it by an odd minimax polynomial, undo the reduction.
// Written with selects only, so the loops that call it vectorise.
inline float fast_atan2(float y, float x) {
  const float ax = std::fabs(x), ay = std::fabs(y);
  const float hi = std::max(ax, ay), lo = std::min(ax, ay);
  const float a = hi > 0 ? lo / hi : 0.0f, s = a * a;
  float r = ((((-0.0117212f * s + 0.05265332f) * s - 0.11643287f) * s + 0.19354346f) * s - 0.33262347f) * s + 0.99997726f;
  r *= a;
  r = ay > ax ? 1.57079637f - r : r;
  r = x < 0 ? 3.14159274f - r : r;
  return y < 0 ? -r : r;
}

// Neighbours are described in batches this long: their coordinates gathered into
// structure-of-arrays buffers, so the feature arithmetic runs on whole SIMD registers.
constexpr size_t kBatch = 64;

// The three angle bins of the Darboux-frame pair features of (p1, n1) with each of `count`
// neighbours (positions x/y/z, normals nx/ny/nz, structure of arrays), as indices into the 33
// bins: theta[j] in [0, 11), alpha[j] in [11, 22), phi[j] in [22, 33). The frame sits on
// whichever point's normal makes the smaller angle with the line joining them. A degenerate pair (coincident points, or a normal along the joining line) gets the
// zero feature. Every branch is a select, so the compiler vectorises the loop.
void pair_feature_bins(const float* p1, const float* n1, const float* __restrict x, const float* __restrict y,
                       const float* __restrict z, const float* __restrict nx, const float* __restrict ny,
                       const float* __restrict nz, size_t count, int32_t* __restrict theta_bin,
                       int32_t* __restrict alpha_bin, int32_t* __restrict phi_bin) {
  for (size_t j = 0; j < count; ++j) {
    float dx = x[j] - p1[0], dy = y[j] - p1[1], dz = z[j] - p1[2];
    const float d = std::sqrt(dx * dx + dy * dy + dz * dz);
    const float a1 = (n1[0] * dx + n1[1] * dy + n1[2] * dz) / d;
    const float a2 = (nx[j] * dx + ny[j] * dy + nz[j] * dz) / d;
    // Frame on the neighbour when its normal is closer to the joining line (seen from it).
    const bool swap = std::fabs(a1) < std::fabs(a2);
    const float ux = swap ? nx[j] : n1[0], uy = swap ? ny[j] : n1[1], uz = swap ? nz[j] : n1[2];
    const float ox = swap ? n1[0] : nx[j], oy = swap ? n1[1] : ny[j], oz = swap ? n1[2] : nz[j];
    dx = swap ? -dx : dx;
    dy = swap ? -dy : dy;
    dz = swap ? -dz : dz;
    const float phi = swap ? -a2 : a1;
    float vx = dy * uz - dz * uy, vy = dz * ux - dx * uz, vz = dx * uy - dy * ux;
    const float vn = std::sqrt(vx * vx + vy * vy + vz * vz);
    vx /= vn;
    vy /= vn;
    vz /= vn;
    const float wx = uy * vz - uz * vy, wy = uz * vx - ux * vz, wz = ux * vy - uy * vx;
    const bool valid = d > 0 && vn > 0;  // else the divisions above made NaNs or infinities
    const float alpha = valid ? vx * ox + vy * oy + vz * oz : 0.0f;
    const float theta = valid ? fast_atan2(wx * ox + wy * oy + wz * oz, ux * ox + uy * oy + uz * oz) : 0.0f;
    const float phi_v = valid ? phi : 0.0f;
    // The scaled values are >= 0 up to rounding, where truncation is floor (and cheaper);
    // anything that rounds below zero lands in bin 0 either way.
    const float s0 = kBins * (theta + kPi) / (2 * kPi), s1 = kBins * (alpha + 1) * 0.5f, s2 = kBins * (phi_v + 1) * 0.5f;
    theta_bin[j] = std::min(kBins - 1, std::max(0, static_cast<int32_t>(s0)));
    alpha_bin[j] = kBins + std::min(kBins - 1, std::max(0, static_cast<int32_t>(s1)));
    phi_bin[j] = 2 * kBins + std::min(kBins - 1, std::max(0, static_cast<int32_t>(s2)));
  }
}

// How many of the descending radii a neighbour at squared distance `sq` lies within.
inline size_t levels_reached(const std::vector<float>& radii_sq_desc, float sq) {
  size_t levels = 0;
  for (float r : radii_sq_desc) levels += sq <= r;  // no early exit: branch-free
  return levels;
}

// Histogram counts go to kCopies interleaved copies, summed at the end: neighbouring pairs
// mostly fall in the same bins, and one copy would make each increment wait for the last.
constexpr size_t kCopies = 4;

// The SPFH of (p, n) at each descending radius, from its neighbours in (pts, normals) other
// than the point `self`: hist (L x 33 floats, level after level) gets each level's bin counts
// scaled to 100 over its pairs. scratch: any vector, reused between calls.
void spfh_levels(const float* p, const float* n, const std::vector<Neighbor>& nbrs, uint32_t self,
                 const float* pts, const float* normals, const std::vector<float>& radii_sq_desc, float* hist,
                 std::vector<float>& scratch) {
  const size_t L = radii_sq_desc.size();
  const size_t stride = kCopies * kDims;
  scratch.assign(L * stride, 0.0f);
  alignas(64) float x[kBatch], y[kBatch], z[kBatch], nx[kBatch], ny[kBatch], nz[kBatch];
  alignas(64) int32_t theta[kBatch], alpha[kBatch], phi[kBatch];
  uint8_t reached[kBatch];
  for (size_t start = 0; start < nbrs.size();) {
    size_t m = 0;  // gather the next batch of neighbours within the largest radius
    for (; start < nbrs.size() && m < kBatch; ++start) {
      const Neighbor nb = nbrs[start];
      const size_t levels = candidate_index(nb) == self ? 0 : levels_reached(radii_sq_desc, candidate_distance(nb));
      if (levels == 0) continue;
      const float* q = pts + 3 * candidate_index(nb);
      const float* qn = normals + 3 * candidate_index(nb);
      x[m] = q[0], y[m] = q[1], z[m] = q[2], nx[m] = qn[0], ny[m] = qn[1], nz[m] = qn[2];
      reached[m++] = static_cast<uint8_t>(levels);
    }
    pair_feature_bins(p, n, x, y, z, nx, ny, nz, m, theta, alpha, phi);
    for (size_t j = 0; j < m; ++j) {
      float* copy = scratch.data() + (j % kCopies) * kDims;
      for (size_t l = 0; l < reached[j]; ++l, copy += stride) {
        ++copy[theta[j]];
        ++copy[alpha[j]];
        ++copy[phi[j]];
      }
    }
  }
  for (size_t l = 0; l < L; ++l) {
    const float* copies = scratch.data() + l * stride;
    float* h = hist + l * kDims;
    for (size_t b = 0; b < kDims; ++b) {
      float total = 0;
      for (size_t c = 0; c < kCopies; ++c) total += copies[c * kDims + b];
      h[b] = total;
    }
    // Every pair adds one count to each sub-histogram: the first one's total is the pairs'.
    float pairs = 0;
    for (int b = 0; b < kBins; ++b) pairs += h[b];
    const float scale = pairs > 0 ? 100.0f / pairs : 0.0f;
    for (size_t b = 0; b < kDims; ++b) h[b] *= scale;
  }
}

// FPFH of one point at each descending squared radius: its own SPFH (own, L x 33) plus its
// neighbours' (other than `self`) spfh_of(l, j) weighted by 1 / squared distance, each of the
// three sub-histograms of the weighted sum scaled to 100 (as Open3D does). One pass over the
// neighbours serves every level. Leaves dst[l] alone when no neighbour is within radius l.
template <class SpfhOf>
void fpfh_levels(const float* own, const std::vector<Neighbor>& nbrs, uint32_t self,
                 const std::vector<float>& radii_sq_desc, SpfhOf&& spfh_of, float* const* dst,
                 std::vector<float>& scratch) {
  const size_t L = radii_sq_desc.size();
  scratch.assign(L * (kDims + 1), 0.0f);  // per level: 33 sums, then the neighbour count
  for (const Neighbor nb : nbrs) {
    const size_t reached = candidate_index(nb) == self ? 0 : levels_reached(radii_sq_desc, candidate_distance(nb));
    const float w = candidate_distance(nb) > 0 ? 1.0f / candidate_distance(nb) : 0.0f;  // a duplicate counts, adds nothing
    for (size_t l = 0; l < reached; ++l) {
      float* __restrict acc = scratch.data() + l * (kDims + 1);
      const float* __restrict h = spfh_of(l, candidate_index(nb));
      for (int b = 0; b < kDims; ++b) acc[b] += w * h[b];
      acc[kDims] += 1;
    }
  }
  for (size_t l = 0; l < L; ++l) {
    const float* acc = scratch.data() + l * (kDims + 1);
    if (acc[kDims] == 0) continue;
    for (int part = 0; part < 3; ++part) {
      double sum = 0;
      for (int b = 0; b < kBins; ++b) sum += acc[part * kBins + b];
      const float scale = sum != 0 ? static_cast<float>(100.0 / sum) : 0.0f;
      for (int b = 0; b < kBins; ++b)
        dst[l][part * kBins + b] = static_cast<float>(acc[part * kBins + b] * scale) + own[l * kDims + part * kBins + b];
    }
  }
}

}  // namespace

std::vector<std::vector<float>> fpfh(const StackedCloud& cloud, const float* normals,
                                     const std::vector<int64_t>& keypoints, const std::vector<double>& radii,
                                     size_t max_neighbors, int num_threads) {
  require(cloud.num_clouds() == 1, "fpfh works on one cloud at a time");
  require(!radii.empty(), "radii must hold at least one radius");
  for (double r : radii) require(std::isfinite(r) && r > 0, "every radius must be a positive finite number");
  const size_t n = cloud.size();
  for (int64_t k : keypoints)
    require(k >= 0 && static_cast<size_t>(k) < n, "keypoints must index the cloud (0 <= index < N)");
  std::vector<int64_t> keys = keypoints;
  if (keys.empty())
    for (size_t i = 0; i < n; ++i) keys.push_back(static_cast<int64_t>(i));
  const size_t num_keys = keys.size();
  const size_t L = radii.size();
  std::vector<std::vector<float>> out(L, std::vector<float>(num_keys * kDims, 0.0f));
  if (n == 0 || num_keys == 0) return out;

  // Radii in descending order; results are written back in the caller's order.
  std::vector<size_t> order(L);
  for (size_t l = 0; l < L; ++l) order[l] = l;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return radii[a] > radii[b]; });
  std::vector<float> radii_sq(L);
  for (size_t l = 0; l < L; ++l) radii_sq[l] = static_cast<float>(radii[order[l]] * radii[order[l]]);
  const double largest = radii[order[0]];

  const SearchIndex index = build_radius_index(cloud, largest, max_neighbors, num_threads);
  const NeighborhoodSearch search(index, largest, max_neighbors);
  const float* pts = cloud.point(0);

  // Each keypoint's neighbourhood is needed twice (its SPFH, then the weighted sum), so the
  // first search keeps it for the second, within a memory budget.
  NeighborhoodCache cache(n);
  std::vector<uint8_t> is_key(n, 0);
  for (int64_t k : keys) is_key[k] = 1;

  // Points whose SPFH some keypoint needs: the keypoints and their neighbours. When the
  // keypoints are most of the cloud, finding out costs more than computing them all.
  const bool most = 2 * num_keys >= n;
  std::vector<std::atomic<uint8_t>> needed(n);
  for (auto& flag : needed) flag.store(most ? 1 : 0, std::memory_order_relaxed);
#pragma omp parallel num_threads(num_threads) if (!most)
  {
    std::vector<Neighbor> nbrs;
#pragma omp for schedule(dynamic, 32)
    for (int64_t k = 0; k < static_cast<int64_t>(most ? 0 : num_keys); ++k) {
      search(pts + 3 * keys[k], nbrs);
      needed[keys[k]].store(1, std::memory_order_relaxed);
      for (const Neighbor nb : nbrs) needed[candidate_index(nb)].store(1, std::memory_order_relaxed);
      cache.offer(static_cast<size_t>(keys[k]), nbrs);
    }
  }

  // Simplified point feature histograms, per level, of every needed point. With a cap the
  // nearest max_neighbors of each radius are a prefix of the sorted list of the largest one.
  std::vector<float> spfh(L * n * kDims, 0.0f);
  // Point-major: a point's levels are one contiguous L x 33 block.
  auto spfh_of = [&](size_t level, size_t point) { return spfh.data() + (point * L + level) * kDims; };
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<Neighbor> nbrs;
    std::vector<float> scratch;
#pragma omp for schedule(dynamic, 32)
    for (int64_t i = 0; i < static_cast<int64_t>(n); ++i) {
      if (!needed[i].load(std::memory_order_relaxed)) continue;
      const std::vector<Neighbor>& found = cache.get(static_cast<size_t>(i), search, pts, nbrs);
      spfh_levels(pts + 3 * i, normals + 3 * i, found, static_cast<uint32_t>(i), pts, normals, radii_sq,
                  spfh_of(0, static_cast<size_t>(i)), scratch);
      if (is_key[i] && &found == &nbrs) cache.offer(static_cast<size_t>(i), nbrs);
    }
  }

#pragma omp parallel num_threads(num_threads)
  {
    std::vector<Neighbor> nbrs;
    std::vector<float> scratch;
    std::vector<float*> dst(L);
#pragma omp for schedule(dynamic, 32)
    for (int64_t k = 0; k < static_cast<int64_t>(num_keys); ++k) {
      const auto i = static_cast<uint32_t>(keys[k]);
      const std::vector<Neighbor>& found = cache.get(i, search, pts, nbrs);
      for (size_t l = 0; l < L; ++l) dst[l] = out[order[l]].data() + static_cast<size_t>(k) * kDims;
      fpfh_levels(spfh_of(0, i), found, i, radii_sq, spfh_of, dst.data(), scratch);
    }
  }
  return out;
}

}  // namespace gcnet
