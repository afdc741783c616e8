#include "gcnet/features/fpfh.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <memory>

#include <omp.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"
#include "gcnet/features/pair_features.hpp"
#include "gcnet/search/neighbors.hpp"
#include "gcnet/search/result_sets.hpp"

namespace gcnet {
namespace {

using pair_features::kBins;
using pair_features::pair_feature_bins;
constexpr int kDims = 3 * kBins;

// A neighbour as pack_candidate(squared distance, index).
using Neighbor = uint64_t;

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

// Neighbours are described in batches this long: their coordinates gathered into
// structure-of-arrays buffers, so the feature arithmetic runs on whole SIMD registers.
constexpr size_t kBatch = 64;

// How many of the descending squared radii each of `count` (<= kBatch) neighbours lies
// within, 0 for the point `self`. Radius by radius, so every loop vectorises.
inline void levels_reached(const Neighbor* nbrs, size_t count, uint32_t self, const std::vector<float>& radii_sq_desc,
                           int32_t* __restrict levels) {
  alignas(64) float sq[kBatch];
  for (size_t j = 0; j < count; ++j) {
    sq[j] = candidate_distance(nbrs[j]);
    levels[j] = 0;
  }
  for (const float r : radii_sq_desc)
    for (size_t j = 0; j < count; ++j) levels[j] += sq[j] <= r;
  for (size_t j = 0; j < count; ++j) levels[j] = candidate_index(nbrs[j]) == self ? 0 : levels[j];
}

// Histogram counts go to kCopies interleaved copies, summed at the end: neighbouring pairs
// mostly fall in the same bins, and one copy would make each increment wait for the last.
constexpr size_t kCopies = 4;

// SPFH at each level from shell counts: a pair is counted once, in the shell of the smallest
// radius it reaches (counts[(l * copies + c) * 33 + b]: shell l, in `copies` interleaved
// copies), and a radius's histogram (hist, L x 33) is the sum of its shell and every smaller
// one's, scaled to 100 over its pairs. Counts are small integers, so the sums are exact.
void spfh_from_shells(const float* counts, size_t copies, size_t L, float* hist) {
  const size_t stride = copies * kDims;
  for (size_t l = L; l-- > 0;) {
    const float* shell = counts + l * stride;
    float* h = hist + l * kDims;
    for (size_t b = 0; b < kDims; ++b) {
      float total = l + 1 < L ? h[kDims + b] : 0.0f;
      for (size_t c = 0; c < copies; ++c) total += shell[c * kDims + b];
      h[b] = total;
    }
  }
  for (size_t l = 0; l < L; ++l) {
    float* h = hist + l * kDims;
    // Every pair adds one count to each sub-histogram: the first one's total is the pairs'.
    float pairs = 0;
    for (int b = 0; b < kBins; ++b) pairs += h[b];
    const float scale = pairs > 0 ? 100.0f / pairs : 0.0f;
    for (size_t b = 0; b < kDims; ++b) h[b] *= scale;
  }
}

// The SPFH of (p, n) at each descending radius, from its neighbours in (pts, normals) other
// than the point `self`: hist (L x 33 floats, level after level) gets each level's bin counts
// scaled to 100 over its pairs. scratch: any vector, reused between calls.
void spfh_levels(const float* p, const float* n, const std::vector<Neighbor>& nbrs, uint32_t self, const float* pts,
                 const float* normals, const std::vector<float>& radii_sq_desc, float* hist,
                 std::vector<float>& scratch) {
  const size_t L = radii_sq_desc.size();
  const size_t stride = kCopies * kDims;
  scratch.assign(L * stride, 0.0f);
  alignas(64) float x[kBatch], y[kBatch], z[kBatch], nx[kBatch], ny[kBatch], nz[kBatch];
  alignas(64) int32_t theta[kBatch], alpha[kBatch], phi[kBatch];
  alignas(64) int32_t levels[kBatch], reached[kBatch], tie[kBatch];
  for (size_t start = 0; start < nbrs.size(); start += kBatch) {
    const size_t count = std::min(kBatch, nbrs.size() - start);
    levels_reached(nbrs.data() + start, count, self, radii_sq_desc, levels);
    size_t m = 0;  // gather the neighbours within the largest radius
    for (size_t j = 0; j < count; ++j) {
      if (levels[j] == 0) continue;
      const uint32_t index = candidate_index(nbrs[start + j]);
      const float* q = pts + 3 * index;
      const float* qn = normals + 3 * index;
      x[m] = q[0], y[m] = q[1], z[m] = q[2], nx[m] = qn[0], ny[m] = qn[1], nz[m] = qn[2];
      reached[m++] = levels[j];
    }
    pair_feature_bins(p, n, x, y, z, nx, ny, nz, m, theta, alpha, phi, tie);
    for (size_t j = 0; j < m; ++j) {
      float* copy = scratch.data() + (reached[j] - 1) * stride + (j % kCopies) * kDims;
      ++copy[theta[j]];
      ++copy[alpha[j]];
      ++copy[phi[j]];
    }
  }
  spfh_from_shells(scratch.data(), kCopies, L, hist);
}

template <size_t Len>
inline void add_scaled(float* __restrict acc, float w, const float* __restrict h) {
  for (size_t b = 0; b < Len; ++b) acc[b] += w * h[b];
}

// FPFH of one point at each descending squared radius: its own SPFH (own, L x 33) plus its
// neighbours' (other than `self`) SPFH at that radius (rows of `spfh`, L x 33 per point)
// weighted by 1 / squared distance, each of the three sub-histograms of the weighted sum
// scaled to 100 (as Open3D does). One pass over the neighbours serves every level. Leaves
// dst[l] alone when no neighbour is within radius l.
void fpfh_levels(const float* own, const std::vector<Neighbor>& nbrs, uint32_t self,
                 const std::vector<float>& radii_sq_desc, const float* spfh, float* const* dst,
                 std::vector<float>& scratch) {
  const size_t L = radii_sq_desc.size();
  const size_t row = L * kDims;
  scratch.assign(row, 0.0f);  // the 33 sums of each level, level after level
  size_t deepest = 0;         // the most levels any neighbour reaches
  float* __restrict acc = scratch.data();
  alignas(64) int32_t levels[kBatch];
  alignas(64) float weight[kBatch];
  for (size_t start = 0; start < nbrs.size(); start += kBatch) {
    const Neighbor* batch = nbrs.data() + start;
    const size_t count = std::min(kBatch, nbrs.size() - start);
    levels_reached(batch, count, self, radii_sq_desc, levels);
    for (size_t j = 0; j < count; ++j) {
      const float sq = candidate_distance(batch[j]);
      weight[j] = sq > 0 ? 1.0f / sq : 0.0f;  // a duplicate point counts, but adds nothing
    }
    for (size_t j = 0; j < count; ++j) {
      const auto reached = static_cast<size_t>(levels[j]);
      deepest = std::max(deepest, reached);
      // A neighbour's SPFH rows are contiguous, largest radius first, so the levels it
      // reaches are one prefix of its block, summed in one pass.
      const float* h = spfh + candidate_index(batch[j]) * row;
      switch (reached) {  // fixed lengths unroll into whole SIMD registers
        case 0:
          break;
        case 1:
          add_scaled<kDims>(acc, weight[j], h);
          break;
        case 2:
          add_scaled<2 * kDims>(acc, weight[j], h);
          break;
        case 3:
          add_scaled<3 * kDims>(acc, weight[j], h);
          break;
        default:
          for (size_t b = 0; b < reached * kDims; ++b) acc[b] += weight[j] * h[b];
      }
    }
  }
  for (size_t l = 0; l < deepest; ++l) {
    const float* level_acc = acc + l * kDims;
    for (int part = 0; part < 3; ++part) {
      double sum = 0;
      for (int b = 0; b < kBins; ++b) sum += level_acc[part * kBins + b];
      const float scale = sum != 0 ? static_cast<float>(100.0 / sum) : 0.0f;
      for (int b = 0; b < kBins; ++b)
        dst[l][part * kBins + b] =
            static_cast<float>(level_acc[part * kBins + b] * scale) + own[l * kDims + part * kBins + b];
    }
  }
}

// The radii, largest first: results are written back in the caller's order through `order`.
struct DescendingRadii {
  std::vector<size_t> order;   // order[l]: the caller's index of the l-th largest radius
  std::vector<float> squared;  // its square, in float32 as the searches compare
};

DescendingRadii sort_radii(const std::vector<double>& radii) {
  const size_t L = radii.size();
  DescendingRadii sorted;
  sorted.order.resize(L);
  for (size_t l = 0; l < L; ++l) sorted.order[l] = l;
  std::sort(sorted.order.begin(), sorted.order.end(), [&](size_t a, size_t b) { return radii[a] > radii[b]; });
  sorted.squared.resize(L);
  for (size_t l = 0; l < L; ++l)
    sorted.squared[l] = static_cast<float>(radii[sorted.order[l]] * radii[sorted.order[l]]);
  return sorted;
}

// The cloud, its normals and its search index, all in the index's own spatial order: the
// points of a scanned run, and their SPFH rows, then lie next to each other in memory, and
// consecutive points share most neighbours. The index is built once, over the caller's
// cloud: a grid is renamed into its cell order (CellGrid::adopt_cell_order), which is the
// grid a build over the reordered cloud makes; where the cloud is too sparse for a grid, the
// tree is built over the reordered cloud. Either way the neighbour lists, and so the sums and
// descriptors, are bit for bit those of an index built over the reordered cloud.
struct OrderedCloud {
  StackedCloud cloud;
  std::vector<float> normals;
  std::vector<uint32_t> rank;  // rank[i]: the position of the caller's point i
  SearchIndex index;
};

OrderedCloud index_in_spatial_order(const StackedCloud& cloud, const float* normals, double radius,
                                    size_t max_neighbors, int num_threads) {
  const size_t n = cloud.size();
  std::unique_ptr<CellGrid> grid = build_radius_grid(cloud, 0, radius, max_neighbors, num_threads);
  // query_order() for either index: the grid's cell order, or a coherent order for a tree.
  const std::vector<uint32_t> perm = grid ? grid->adopt_cell_order() : coherent_order(cloud, 0, num_threads);
  OrderedCloud out{StackedCloud{std::vector<float>(3 * n), cloud.offsets, cloud.centres}, std::vector<float>(3 * n),
                   std::vector<uint32_t>(n), SearchIndex{}};
  for (size_t r = 0; r < n; ++r) {
    out.rank[perm[r]] = static_cast<uint32_t>(r);
    for (int d = 0; d < 3; ++d) {
      out.cloud.xyz[3 * r + d] = cloud.xyz[3 * perm[r] + d];
      out.normals[3 * r + d] = normals[3 * perm[r] + d];
    }
  }
  out.index.grids.resize(1);
  out.index.trees.resize(1);
  if (grid)
    out.index.grids[0] = std::move(grid);
  else
    out.index.trees[0] = std::make_unique<CloudTree>(out.cloud, 0);
  return out;
}

// Which points' SPFH some keypoint needs: the keypoints and their neighbours (keys in
// positions, visited in key_order). Each keypoint's list is offered to `cache` for the
// weighting pass. When the keypoints are most of the cloud, finding out costs more than
// computing them all, and every point is marked.
std::vector<std::atomic<uint8_t>> mark_needed(const std::vector<int64_t>& keys, const std::vector<uint32_t>& key_order,
                                              size_t n, const NeighborhoodSearch& search, const float* pts,
                                              NeighborhoodCache& cache, int num_threads) {
  const size_t num_keys = keys.size();
  const bool most = 2 * num_keys >= n;
  std::vector<std::atomic<uint8_t>> needed(n);
  for (auto& flag : needed) flag.store(most ? 1 : 0, std::memory_order_relaxed);
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads) if (!most)
  {
    std::vector<Neighbor> nbrs;
#pragma omp for schedule(dynamic, 32)
    for (int64_t o = 0; o < static_cast<int64_t>(most ? 0 : num_keys); ++o)
      errors.run([&] {
        const int64_t key = keys[key_order[o]];
        search(pts + 3 * key, nbrs);
        needed[key].store(1, std::memory_order_relaxed);
        for (const Neighbor nb : nbrs) needed[candidate_index(nb)].store(1, std::memory_order_relaxed);
        cache.offer(static_cast<size_t>(key), nbrs);
      });
  }
  errors.rethrow();
  return needed;
}

// Simplified point feature histograms, per level, of every needed point: point-major, a
// point's levels one contiguous L x 33 block (the rows fpfh_levels reads). With a cap the
// nearest max_neighbors of each radius are a prefix of the sorted list of the largest one.
// A keypoint searched here (not kept by mark_needed) offers its list to `cache`.
std::vector<float> spfh_of_needed(const std::vector<std::atomic<uint8_t>>& needed, const std::vector<uint8_t>& is_key,
                                  const NeighborhoodSearch& search, const float* pts, const float* normals,
                                  const std::vector<float>& radii_sq, NeighborhoodCache& cache, int num_threads) {
  const size_t n = needed.size();
  const size_t L = radii_sq.size();
  std::vector<float> spfh(L * n * kDims, 0.0f);
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<Neighbor> nbrs;
    std::vector<float> scratch;
#pragma omp for schedule(dynamic, 32)
    for (int64_t i = 0; i < static_cast<int64_t>(n); ++i) {
      if (!needed[i].load(std::memory_order_relaxed)) continue;
      errors.run([&] {
        const std::vector<Neighbor>& found = cache.get(static_cast<size_t>(i), search, pts, nbrs);
        spfh_levels(pts + 3 * i, normals + 3 * i, found, static_cast<uint32_t>(i), pts, normals, radii_sq,
                    spfh.data() + static_cast<size_t>(i) * L * kDims, scratch);
        if (is_key[i] && &found == &nbrs) cache.offer(static_cast<size_t>(i), nbrs);
      });
    }
  }
  errors.rethrow();
  return spfh;
}

// The tables spfh_symmetric keeps per thread may take this many bytes in all; beyond it the
// SPFH are computed point by point (spfh_of_needed).
constexpr size_t kSymmetricBudget = size_t{256} << 20;

// SPFH of every point (the layout of spfh_of_needed) when every point's is needed and the
// lists are uncapped, so symmetric: j is in i's list exactly when i is in j's, at the same
// squared distance (the same float32 arithmetic on negated differences). Each unordered pair
// is then described once, from its lower index i, and counted in both points' shells:
// f(j, i) equals f(i, j) bit for bit, since every term of one is the exact negation of the
// other's and the frame test |a1| < |a2| flips with them; only at a tie, |a1| == |a2|, does
// each point keep the frame on itself (as Open3D does), and there f(j, i) is described again
// from j. So the SPFH are those of the point-by-point pass exactly. Counts go to one shell
// table per thread, summed after: integer counts are exact in float32, so which thread
// counted a pair changes nothing. Keypoints' lists go to `cache`.
std::vector<float> spfh_symmetric(const std::vector<uint8_t>& is_key, const NeighborhoodSearch& search,
                                  const float* pts, const float* normals, const std::vector<float>& radii_sq,
                                  NeighborhoodCache& cache, int num_threads) {
  const size_t n = is_key.size();
  const size_t L = radii_sq.size();
  const size_t row = L * kDims;
  const size_t stride = kCopies * kDims;
  const auto threads = static_cast<size_t>(std::max(1, num_threads));
  std::vector<std::vector<float>> tables(threads, std::vector<float>(n * row, 0.0f));
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
  {
    float* const table = tables[static_cast<size_t>(omp_get_thread_num())].data();
    std::vector<Neighbor> nbrs;
    std::vector<float> local;  // point i's own shells, kCopies interleaved copies
    alignas(64) float x[kBatch], y[kBatch], z[kBatch], nx[kBatch], ny[kBatch], nz[kBatch];
    alignas(64) int32_t theta[kBatch], alpha[kBatch], phi[kBatch];
    alignas(64) int32_t levels[kBatch], reached[kBatch], tie[kBatch];
    alignas(64) int32_t theta_back, alpha_back, phi_back, tie_back;
    alignas(64) uint32_t partner[kBatch];
#pragma omp for schedule(dynamic, 32)
    for (int64_t ii = 0; ii < static_cast<int64_t>(n); ++ii)
      errors.run([&] {
        const auto i = static_cast<uint32_t>(ii);
        const std::vector<Neighbor>& found = cache.get(i, search, pts, nbrs);
        local.assign(L * stride, 0.0f);
        for (size_t start = 0; start < found.size(); start += kBatch) {
          const size_t count = std::min(kBatch, found.size() - start);
          levels_reached(found.data() + start, count, i, radii_sq, levels);
          size_t m = 0;  // gather the partners above i within the largest radius
          for (size_t j = 0; j < count; ++j) {
            const uint32_t index = candidate_index(found[start + j]);
            if (levels[j] == 0 || index < i) continue;
            const float* q = pts + 3 * index;
            const float* qn = normals + 3 * index;
            x[m] = q[0], y[m] = q[1], z[m] = q[2], nx[m] = qn[0], ny[m] = qn[1], nz[m] = qn[2];
            partner[m] = index;
            reached[m++] = levels[j];
          }
          pair_feature_bins(pts + 3 * i, normals + 3 * i, x, y, z, nx, ny, nz, m, theta, alpha, phi, tie);
          for (size_t j = 0; j < m; ++j) {
            const size_t shell = static_cast<size_t>(reached[j] - 1);
            float* own = local.data() + shell * stride + (j % kCopies) * kDims;
            ++own[theta[j]];
            ++own[alpha[j]];
            ++own[phi[j]];
            float* other = table + partner[j] * row + shell * kDims;
            if (tie[j]) {  // rare: the partner's own frame gives another feature, described from it
              const float* p = pts + 3 * i;
              const float* pn = normals + 3 * i;
              pair_feature_bins(pts + 3 * partner[j], normals + 3 * partner[j], p, p + 1, p + 2, pn, pn + 1, pn + 2, 1,
                                &theta_back, &alpha_back, &phi_back, &tie_back);
              ++other[theta_back];
              ++other[alpha_back];
              ++other[phi_back];
            } else {
              ++other[theta[j]];
              ++other[alpha[j]];
              ++other[phi[j]];
            }
          }
        }
        float* mine = table + i * row;
        for (size_t l = 0; l < L; ++l)
          for (size_t b = 0; b < kDims; ++b) {
            float total = 0;
            for (size_t c = 0; c < kCopies; ++c) total += local[l * stride + c * kDims + b];
            mine[l * kDims + b] += total;
          }
        if (is_key[i] && &found == &nbrs) cache.offer(i, nbrs);
      });
  }
  errors.rethrow();
  // Sum the tables into the first, then each point's shells into its SPFH.
  std::vector<float> spfh(n * row, 0.0f);
  float* const total = tables[0].data();
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t i = 0; i < static_cast<int64_t>(n); ++i) {
    float* shells = total + static_cast<size_t>(i) * row;
    for (size_t t = 1; t < threads; ++t)
      for (size_t e = 0; e < row; ++e) shells[e] += tables[t][static_cast<size_t>(i) * row + e];
    spfh_from_shells(shells, 1, L, spfh.data() + static_cast<size_t>(i) * row);
  }
  return spfh;
}

// The weighting: each keypoint's FPFH at every radius from its own and its neighbours' SPFH,
// into row k of out[radii.order[l]] (the caller's radius order and keypoint order).
void weight_spfh(const std::vector<int64_t>& keys, const std::vector<uint32_t>& key_order, const DescendingRadii& radii,
                 const std::vector<float>& spfh, const NeighborhoodSearch& search, const float* pts,
                 const NeighborhoodCache& cache, std::vector<std::vector<float>>& out, int num_threads) {
  const size_t L = radii.squared.size();
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<Neighbor> nbrs;
    std::vector<float> scratch;
    std::vector<float*> dst;
    errors.run([&] { dst.resize(L); });
#pragma omp for schedule(dynamic, 32)
    for (int64_t o = 0; o < static_cast<int64_t>(keys.size()); ++o)
      errors.run([&] {
        const size_t k = key_order[o];
        const auto i = static_cast<uint32_t>(keys[k]);
        const std::vector<Neighbor>& found = cache.get(i, search, pts, nbrs);
        for (size_t l = 0; l < L; ++l) dst[l] = out[radii.order[l]].data() + k * kDims;
        fpfh_levels(spfh.data() + static_cast<size_t>(i) * L * kDims, found, i, radii.squared, spfh.data(), dst.data(),
                    scratch);
      });
  }
  errors.rethrow();
}

}  // namespace

std::vector<std::vector<float>> fpfh(const StackedCloud& cloud, const float* normals,
                                     const std::vector<int64_t>& keypoints, const std::vector<double>& radii,
                                     size_t max_neighbors, int num_threads) {
  require(cloud.num_clouds() == 1, "fpfh works on one cloud at a time");
  require(!radii.empty(), "radii must hold at least one radius");
  for (double r : radii) require_radius(r, "radii");
  const size_t n = cloud.size();
  // A cap above the cloud's size keeps every neighbour: it would only size buffers.
  max_neighbors = std::min(max_neighbors, n);
  for (int64_t k : keypoints)
    require(k >= 0 && static_cast<size_t>(k) < n, "keypoints must index the cloud (0 <= index < N)");
  std::vector<int64_t> keys = keypoints;
  if (keys.empty())
    for (size_t i = 0; i < n; ++i) keys.push_back(static_cast<int64_t>(i));
  const size_t num_keys = keys.size();
  std::vector<std::vector<float>> out(radii.size(), std::vector<float>(num_keys * kDims, 0.0f));
  if (n == 0 || num_keys == 0) return out;

  const DescendingRadii sorted_radii = sort_radii(radii);
  const double largest = radii[sorted_radii.order[0]];
  // One index, one neighbour search per point at the largest radius, serving every radius.
  const OrderedCloud ordered = index_in_spatial_order(cloud, normals, largest, max_neighbors, num_threads);
  const float* pts = ordered.cloud.point(0);
  const NeighborhoodSearch search(ordered.index, largest, max_neighbors);
  for (int64_t& k : keys) k = ordered.rank[k];
  // Keypoints in memory order too; out[] rows stay in the caller's order.
  std::vector<uint32_t> key_order(num_keys);
  for (size_t k = 0; k < num_keys; ++k) key_order[k] = static_cast<uint32_t>(k);
  std::sort(key_order.begin(), key_order.end(), [&](uint32_t a, uint32_t b) { return keys[a] < keys[b]; });
  std::vector<uint8_t> is_key(n, 0);
  for (int64_t k : keys) is_key[k] = 1;

  // Each keypoint's neighbourhood is needed twice (its SPFH, then the weighting), so the first
  // search keeps it for the second, within a memory budget.
  NeighborhoodCache cache(n);
  const std::vector<std::atomic<uint8_t>> needed = mark_needed(keys, key_order, n, search, pts, cache, num_threads);
  const bool all_needed = 2 * num_keys >= n;  // as mark_needed decides
  const size_t threads = static_cast<size_t>(std::max(1, num_threads));
  const bool symmetric =
      max_neighbors == 0 && all_needed && threads * n * radii.size() * kDims * sizeof(float) <= kSymmetricBudget;
  const std::vector<float> spfh =
      symmetric ? spfh_symmetric(is_key, search, pts, ordered.normals.data(), sorted_radii.squared, cache, num_threads)
                : spfh_of_needed(needed, is_key, search, pts, ordered.normals.data(), sorted_radii.squared, cache,
                                 num_threads);
  weight_spfh(keys, key_order, sorted_radii, spfh, search, pts, cache, out, num_threads);
  return out;
}

}  // namespace gcnet
