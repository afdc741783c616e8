#include "gcnet/raycast/raycast.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/threads.hpp"

// GCC / Clang vector extensions for the box arithmetic (AVX where the build targets it, SSE2
// pairs otherwise); the plain loops they replace compute the same values, and are what other
// compilers (or -DGCNET_RAYCAST_SCALAR) get.
#if defined(__GNUC__) && !defined(GCNET_RAYCAST_SCALAR)
#define GCNET_RAYCAST_VECTORS 1
#endif

namespace gcnet {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
// The slab test's exit distances are scaled up by this much so that rounding never culls a box
// that the ray touches (Ize, "Robust BVH ray traversal", JCGT 2013: 1 + 2 gamma_3 suffices).
constexpr double kSlack = 1.0 + 4.0 * std::numeric_limits<double>::epsilon();

// Binned surface area heuristic: kBins candidate planes per axis, a leaf of at most kMaxLeaf
// triangles when splitting does not pay (a box test costs about one triangle test).
constexpr int kBins = 16;
constexpr uint32_t kMaxLeaf = 8;
constexpr double kTraversalCost = 1.0;
// Past this depth nodes are halved at the centroid median, so the depth stays below
// kMedianDepth + 32 whatever the mesh: the traversal stack below has a fixed size.
constexpr int kMedianDepth = 40;
constexpr int kStackSize = 3 * 128;  // up to three pushes per level

// A float no greater (down) or no smaller (up) than x, so that float boxes still enclose.
float round_down(double x) {
  const float f = static_cast<float>(x);
  return static_cast<double>(f) > x ? std::nextafter(f, -std::numeric_limits<float>::infinity()) : f;
}
float round_up(double x) {
  const float f = static_cast<float>(x);
  return static_cast<double>(f) < x ? std::nextafter(f, std::numeric_limits<float>::infinity()) : f;
}

constexpr float kInfF = std::numeric_limits<float>::infinity();

// The builder's boxes, in float (the nodes store float boxes anyway), four lanes wide so that
// growing one is two vector operations; lane 3 is padding.
struct Box {
  alignas(16) float lo[4] = {kInfF, kInfF, kInfF, kInfF};
  alignas(16) float hi[4] = {-kInfF, -kInfF, -kInfF, -kInfF};

  void grow(const float* lo_in, const float* hi_in) {
#ifdef GCNET_RAYCAST_VECTORS
    typedef float f4 __attribute__((vector_size(16)));
    f4 a, b, c, d;
    __builtin_memcpy(&a, lo, 16);
    __builtin_memcpy(&b, lo_in, 16);
    __builtin_memcpy(&c, hi, 16);
    __builtin_memcpy(&d, hi_in, 16);
    a = b < a ? b : a;
    c = c < d ? d : c;
    __builtin_memcpy(lo, &a, 16);
    __builtin_memcpy(hi, &c, 16);
#else
    for (int k = 0; k < 4; ++k) {
      lo[k] = std::min(lo[k], lo_in[k]);
      hi[k] = std::max(hi[k], hi_in[k]);
    }
#endif
  }
  void grow(const Box& b) { grow(b.lo, b.hi); }
  double half_area() const {
    if (lo[0] > hi[0]) return 0.0;
    const double x = double(hi[0]) - lo[0], y = double(hi[1]) - lo[1], z = double(hi[2]) - lo[2];
    return x * y + y * z + z * x;
  }
};

// The hierarchy as the builder makes it: one node per box. Leaves have count > 0.
struct BuildNode {
  Box box;
  uint32_t first = 0;  // leaf: first triangle (hierarchy order); inner: the second child
  uint32_t count = 0;
};

// A triangle as the builder sees it: its bounds, the centre of those (which splits sort by)
// and its index. The builder reorders these records themselves, so each pass reads them in turn.
struct Ref {
  alignas(16) float lo[4];  // rounded outwards from the float64 bounds; lane 3 is 0
  alignas(16) float hi[4];
  alignas(16) float centre[4];
  uint32_t id;
};

// Top-down binned-SAH build. Sequential and deterministic: the same mesh always gives the same
// hierarchy. `refs` ends up in leaf order.
class Builder {
 public:
  explicit Builder(std::vector<Ref>& refs) : refs_(refs) {
    nodes.reserve(2 * refs.size());
    build(0, static_cast<uint32_t>(refs.size()), 0);
  }

  std::vector<BuildNode> nodes;  // depth-first: an inner node's first child follows it

 private:
  uint32_t build(uint32_t begin, uint32_t end, int depth) {
    const auto index = static_cast<uint32_t>(nodes.size());
    nodes.emplace_back();
    Box box, cbox;
    for (uint32_t i = begin; i < end; ++i) {
      box.grow(refs_[i].lo, refs_[i].hi);
      cbox.grow(refs_[i].centre, refs_[i].centre);
    }
    nodes[index].box = box;
    const uint32_t n = end - begin;
    auto leaf = [&] {
      nodes[index].first = begin;
      nodes[index].count = n;
      return index;
    };
    if (n <= 2) return leaf();

    int axis = 0;
    for (int a = 1; a < 3; ++a)
      if (cbox.hi[a] - cbox.lo[a] > cbox.hi[axis] - cbox.lo[axis]) axis = a;
    uint32_t mid = begin;
    if (depth < kMedianDepth && cbox.hi[axis] > cbox.lo[axis]) {
      const auto [split_axis, split_bin, cost] = best_split(begin, end, cbox);
      const bool leaf_pays = box.half_area() * n <= kTraversalCost * box.half_area() + cost;
      if ((split_axis < 0 || leaf_pays) && n <= kMaxLeaf) return leaf();
      if (split_axis >= 0) {
        axis = split_axis;
        const float lo = cbox.lo[axis];
        const double scale = kBins / (double(cbox.hi[axis]) - lo);
        auto* split = std::partition(refs_.data() + begin, refs_.data() + end,
                                     [&](const Ref& r) { return bin_of(r.centre[axis], lo, scale) <= split_bin; });
        mid = static_cast<uint32_t>(split - refs_.data());
      }
    } else if (n <= kMaxLeaf) {
      return leaf();  // every centroid coincides (or too deep): nothing to gain by splitting
    }
    if (mid <= begin || mid >= end) {
      // Deep in the tree, or no plane separates the centroids: halve at the median (ties by index).
      mid = begin + n / 2;
      std::nth_element(refs_.begin() + begin, refs_.begin() + mid, refs_.begin() + end,
                       [&](const Ref& x, const Ref& y) {
                         return x.centre[axis] < y.centre[axis] || (x.centre[axis] == y.centre[axis] && x.id < y.id);
                       });
    }
    build(begin, mid, depth + 1);
    const uint32_t second = build(mid, end, depth + 1);
    nodes[index].first = second;
    return index;
  }

  // bin_of uses the same expression for binning and for partitioning, so the two sides of a
  // split hold exactly the triangles its cost counted.
  static int bin_of(float c, float lo, double scale) {
    return std::min(kBins - 1, static_cast<int>((double(c) - lo) * scale));
  }

  struct Split {
    int axis;  // -1: none
    int bin;   // bins <= bin go first
    double cost;
  };

  // The cheapest plane between centroid bins on any axis, binned in one pass.
  Split best_split(uint32_t begin, uint32_t end, const Box& cbox) const {
    std::array<double, 3> scale{};
    for (int a = 0; a < 3; ++a) {
      const double extent = double(cbox.hi[a]) - cbox.lo[a];
      scale[a] = extent > 0 ? kBins / extent : 0.0;
    }
    std::array<std::array<Box, kBins>, 3> bins;
    std::array<std::array<uint32_t, kBins>, 3> counts{};
    for (uint32_t i = begin; i < end; ++i) {
      const Ref& r = refs_[i];
      for (int a = 0; a < 3; ++a) {
        const int b = bin_of(r.centre[a], cbox.lo[a], scale[a]);
        counts[a][b]++;
        bins[a][b].grow(r.lo, r.hi);
      }
    }
    const uint32_t n = end - begin;
    Split best{-1, -1, kInf};
    for (int a = 0; a < 3; ++a) {
      if (scale[a] == 0) continue;
      std::array<double, kBins> right_cost{};  // area x count of bins b..kBins-1
      Box right;
      uint32_t right_count = 0;
      for (int b = kBins - 1; b > 0; --b) {
        right.grow(bins[a][b]);
        right_count += counts[a][b];
        right_cost[b] = right.half_area() * right_count;
      }
      Box left;
      uint32_t left_count = 0;
      for (int b = 0; b < kBins - 1; ++b) {
        left.grow(bins[a][b]);
        left_count += counts[a][b];
        if (left_count == 0 || left_count == n) continue;
        const double cost = left.half_area() * left_count + right_cost[b + 1];
        if (cost < best.cost) best = {a, b, cost};
      }
    }
    return best;
  }

  std::vector<Ref>& refs_;
};

// The per-ray constants of the watertight test: the axis kz along which the direction is
// largest becomes the ray's z after a shear (kx, ky keep the winding when d[kz] < 0).
struct ShearedRay {
  double o[3];
  int kx, ky, kz;
  double sx, sy, sz;

  ShearedRay(const double* origin, const double* d) {
    for (int a = 0; a < 3; ++a) o[a] = origin[a];
    kz = 0;
    if (std::abs(d[1]) > std::abs(d[kz])) kz = 1;
    if (std::abs(d[2]) > std::abs(d[kz])) kz = 2;
    kx = (kz + 1) % 3;
    ky = (kx + 1) % 3;
    if (d[kz] < 0) std::swap(kx, ky);
    sx = d[kx] / d[kz];
    sy = d[ky] / d[kz];
    sz = 1.0 / d[kz];
  }

  // Distance to the triangle (a, b, c), or +inf. Each edge's 2-D function is computed from its
  // two end points alone, so the triangles either side of an edge get exactly opposite values.
  double intersect(const double* a, const double* b, const double* c) const {
    const double az = a[kz] - o[kz], bz = b[kz] - o[kz], cz = c[kz] - o[kz];
    const double ax = (a[kx] - o[kx]) - sx * az, ay = (a[ky] - o[ky]) - sy * az;
    const double bx = (b[kx] - o[kx]) - sx * bz, by = (b[ky] - o[ky]) - sy * bz;
    const double cx = (c[kx] - o[kx]) - sx * cz, cy = (c[ky] - o[ky]) - sy * cz;
    const double u = cx * by - cy * bx;
    const double v = ax * cy - ay * cx;
    const double w = bx * ay - by * ax;
    if ((u < 0 || v < 0 || w < 0) && (u > 0 || v > 0 || w > 0)) return kInf;
    const double det = u + v + w;
    if (det == 0) return kInf;  // the ray grazes the triangle's plane, or the triangle has no area
    const double t = (u * (sz * az) + v * (sz * bz) + w * (sz * cz)) / det;
    return t > 0 ? t : kInf;
  }
};

// Four boxes (lo[axis][box], hi[axis][box]) against one ray: t_near[c] where it enters box c,
// t_far[c] where it leaves (capped at t_far_max); it enters box c iff t_near[c] <= t_far[c].
// negative[a]: the ray runs towards -a, entering a slab at hi. Written max(bound, x) and
// min(bound, x) so that a NaN x (a zero direction component, the origin on the plane) leaves
// the bound as it was: such a box is kept.
void slab_test(const float (&lo)[3][4], const float (&hi)[3][4], const double* o, const double* inv,
               const double* inv_far, const bool* negative, double t_far_max, double* t_near, double* t_far) {
#ifdef GCNET_RAYCAST_VECTORS
  // One lane per box: the same operations in the same order as the loop below.
  typedef double d4 __attribute__((vector_size(32)));
  typedef float f4 __attribute__((vector_size(16)));
  d4 vn = {0.0, 0.0, 0.0, 0.0};
  d4 vf = {t_far_max, t_far_max, t_far_max, t_far_max};
  for (int a = 0; a < 3; ++a) {
    f4 enter, leave;
    __builtin_memcpy(&enter, negative[a] ? hi[a] : lo[a], sizeof enter);
    __builtin_memcpy(&leave, negative[a] ? lo[a] : hi[a], sizeof leave);
    const d4 t0 = (__builtin_convertvector(enter, d4) - o[a]) * inv[a];
    const d4 t1 = (__builtin_convertvector(leave, d4) - o[a]) * inv_far[a];
    vn = vn < t0 ? t0 : vn;
    vf = t1 < vf ? t1 : vf;
  }
  __builtin_memcpy(t_near, &vn, sizeof vn);
  __builtin_memcpy(t_far, &vf, sizeof vf);
#else
  for (int c = 0; c < 4; ++c) {
    t_near[c] = 0.0;
    t_far[c] = t_far_max;
    for (int a = 0; a < 3; ++a) {
      const float enter = negative[a] ? hi[a][c] : lo[a][c], leave = negative[a] ? lo[a][c] : hi[a][c];
      t_near[c] = std::max(t_near[c], (double(enter) - o[a]) * inv[a]);
      t_far[c] = std::min(t_far[c], (double(leave) - o[a]) * inv_far[a]);
    }
  }
#endif
}

}  // namespace

RaycastScene::RaycastScene(const double* vertices, size_t num_vertices, const int64_t* triangles,
                           size_t num_triangles) {
  require(num_triangles > 0, "triangles must not be empty");
  require(num_triangles < std::numeric_limits<uint32_t>::max() / 2, "triangles: too many for the hierarchy");
  for (size_t i = 0; i < 3 * num_vertices; ++i)
    if (!std::isfinite(vertices[i]))
      throw std::invalid_argument("vertices must be finite (row " + std::to_string(i / 3) + ")");
  for (size_t i = 0; i < 3 * num_triangles; ++i)
    if (triangles[i] < 0 || static_cast<uint64_t>(triangles[i]) >= num_vertices)
      throw std::invalid_argument("triangles row " + std::to_string(i / 3) + " refers to vertex " +
                                  std::to_string(triangles[i]) + ", outside [0, " + std::to_string(num_vertices) + ")");

  std::vector<Ref> refs(num_triangles);
  normals_.assign(3 * num_triangles, 0.0);
  for (size_t f = 0; f < num_triangles; ++f) {
    const double* p[3];
    for (int k = 0; k < 3; ++k) p[k] = vertices + 3 * triangles[3 * f + k];
    Ref& r = refs[f];
    r.id = static_cast<uint32_t>(f);
    for (int a = 0; a < 3; ++a) {
      r.lo[a] = round_down(std::min({p[0][a], p[1][a], p[2][a]}));
      r.hi[a] = round_up(std::max({p[0][a], p[1][a], p[2][a]}));
      r.centre[a] = 0.5f * r.lo[a] + 0.5f * r.hi[a];  // halves first: no overflow near FLT_MAX
    }
    r.lo[3] = r.hi[3] = r.centre[3] = 0.0f;
    const double e1[3] = {p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]};
    const double e2[3] = {p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]};
    const double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]};
    const double length = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    if (length > 0)
      for (int a = 0; a < 3; ++a) normals_[3 * f + a] = n[a] / length;
  }
  const std::vector<BuildNode> built = Builder(refs).nodes;

  // Collapse the binary hierarchy into one of four children per node: an inner node takes its
  // two children, then keeps replacing the inner child of largest area by that child's own two
  // children while it has fewer than four.
  nodes_.reserve(built.size() / 2 + 1);
  struct Pending {
    uint32_t node;   // the Node to fill
    uint32_t built;  // its BuildNode
  };
  std::vector<Pending> todo{{0, 0}};
  nodes_.emplace_back();
  while (!todo.empty()) {
    const Pending job = todo.back();
    todo.pop_back();
    std::vector<uint32_t> kids;
    if (built[job.built].count > 0) {
      kids.push_back(job.built);  // the whole mesh is one leaf
    } else {
      kids = {job.built + 1, built[job.built].first};
      while (kids.size() < 4) {
        int widest = -1;
        for (size_t k = 0; k < kids.size(); ++k)
          if (built[kids[k]].count == 0 &&
              (widest < 0 || built[kids[k]].box.half_area() > built[kids[widest]].box.half_area()))
            widest = static_cast<int>(k);
        if (widest < 0) break;
        const uint32_t b = kids[widest];
        kids[widest] = b + 1;
        kids.push_back(built[b].first);
      }
    }
    for (int c = 0; c < 4; ++c) {
      Node& node = nodes_[job.node];
      if (c >= static_cast<int>(kids.size())) {
        for (int a = 0; a < 3; ++a) {
          node.lo[a][c] = std::numeric_limits<float>::infinity();
          node.hi[a][c] = -std::numeric_limits<float>::infinity();
        }
        node.child[c] = 0;
        node.count[c] = 1;  // never entered
        continue;
      }
      const BuildNode& kid = built[kids[c]];
      for (int a = 0; a < 3; ++a) {
        node.lo[a][c] = kid.box.lo[a];
        node.hi[a][c] = kid.box.hi[a];
      }
      node.count[c] = kid.count;
      if (kid.count > 0) {
        node.child[c] = kid.first;
      } else {
        node.child[c] = static_cast<uint32_t>(nodes_.size());
        todo.push_back({node.child[c], kids[c]});
        nodes_.emplace_back();  // invalidates `node`, which is not used again this round
      }
    }
  }

  triangles_.resize(num_triangles);
  triangle_ids_.resize(num_triangles);
  for (size_t i = 0; i < num_triangles; ++i) {
    const uint32_t f = refs[i].id;
    triangle_ids_[i] = f;
    for (int k = 0; k < 3; ++k)
      for (int a = 0; a < 3; ++a) triangles_[i].v[k][a] = vertices[3 * triangles[3 * f + k] + a];
  }
}

template <class T>
void RaycastScene::trace(const T* ray, double& t_best, int64_t& hit) const {
  const double o[3] = {double(ray[0]), double(ray[1]), double(ray[2])};
  const double d[3] = {double(ray[3]), double(ray[4]), double(ray[5])};
  const ShearedRay sheared(o, d);
  // Slab test constants. A zero direction component gives an infinite inverse: the slab
  // distances are then +-inf (origin outside the slab: the box is culled) or NaN (origin on a
  // slab plane), and std::max / std::min with the running bound first ignore a NaN, so such a
  // box is kept. Either way no box the ray touches is culled.
  double inv[3], inv_far[3];
  bool negative[3];  // the ray enters a slab at hi and leaves at lo
  for (int a = 0; a < 3; ++a) {
    inv[a] = 1.0 / d[a];
    inv_far[a] = inv[a] * kSlack;
    negative[a] = std::signbit(inv[a]);
  }

  struct Item {
    double t_enter;  // where the ray enters it (skipped once t_best is nearer)
    uint32_t ref;    // node index, or first triangle of a leaf
    uint32_t count;  // 0 for a node, else the leaf's triangle count
  };
  Item stack[kStackSize];
  int top = 0;
  t_best = kInf;
  hit = -1;
  Item item{0.0, 0, 0};  // the root
  while (true) {
    if (item.count > 0) {
      for (uint32_t i = item.ref; i < item.ref + item.count; ++i) {
        const Triangle& tri = triangles_[i];
        const double t = sheared.intersect(tri.v[0], tri.v[1], tri.v[2]);
        if (t < t_best || (t == t_best && t < kInf && triangle_ids_[i] < hit)) {
          t_best = t;
          hit = triangle_ids_[i];
        }
      }
    } else {
      const Node& node = nodes_[item.ref];
      double t_near[4], t_far[4];
      slab_test(node.lo, node.hi, o, inv, inv_far, negative, t_best * kSlack, t_near, t_far);
      // The children entered, nearest first (insertion sort of at most four).
      Item entered[4];
      int count = 0;
      for (int c = 0; c < 4; ++c) {
        if (!(t_near[c] <= t_far[c])) continue;
        Item next{t_near[c], node.child[c], node.count[c]};
        int k = count++;
        for (; k > 0 && entered[k - 1].t_enter > next.t_enter; --k) entered[k] = entered[k - 1];
        entered[k] = next;
      }
      if (count > 0) {
        // The farther ones wait on the stack, the nearest of them on top.
        for (int k = count - 1; k > 0; --k) stack[top++] = entered[k];
        item = entered[0];
        continue;
      }
    }
    // The next item still within reach: t_best may have come nearer since it was pushed.
    do {
      if (top == 0) return;
      item = stack[--top];
    } while (item.t_enter > t_best * kSlack);
  }
}

template <class T>
RayHits RaycastScene::cast(const T* rays, size_t num_rays, int num_threads) const {
  const int threads = resolve_num_threads(num_threads);
  RayHits hits;
  hits.t_hit.assign(num_rays, kInf);
  hits.triangle.assign(num_rays, -1);
  hits.normal.assign(3 * num_rays, 0.0);
  const auto n = static_cast<int64_t>(num_rays);
  int64_t first_bad = n;
  // Rays cost unequal work (a miss high over a street is cheap): dynamic chunks. Each ray is
  // traced alone, so the schedule never changes a result.
#pragma omp parallel for num_threads(threads) schedule(dynamic, 256) reduction(min : first_bad)
  for (int64_t r = 0; r < n; ++r) {
    const T* ray = rays + 6 * r;
    bool ok = true;
    for (int k = 0; k < 6; ++k) ok = ok && std::isfinite(ray[k]);
    if (!ok || (ray[3] == 0 && ray[4] == 0 && ray[5] == 0)) {
      first_bad = std::min(first_bad, r);
      continue;
    }
    double t;
    int64_t f;
    trace(ray, t, f);
    if (f >= 0) {
      hits.t_hit[r] = t;
      hits.triangle[r] = f;
      for (int a = 0; a < 3; ++a) hits.normal[3 * r + a] = normals_[3 * f + a];
    }
  }
  require(first_bad == n, "rays must be finite with non-zero directions (row " + std::to_string(first_bad) + ")");
  return hits;
}

template RayHits RaycastScene::cast<float>(const float*, size_t, int) const;
template RayHits RaycastScene::cast<double>(const double*, size_t, int) const;

}  // namespace gcnet
