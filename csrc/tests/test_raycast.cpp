// The ray caster (RaycastScene, what gcnet.data.synthetic scans with) against closed forms: rays
// at an axis-aligned box of 12 triangles, whose hit distance is the slab method's entry (or,
// from inside, exit) distance and whose normal is the face's outward axis; a ray at a known
// point of one triangle; misses; and the same hits at any thread count.

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <vector>

#include "check.hpp"
#include "gcnet/raycast/raycast.hpp"
#include "random_data.hpp"

using gcnet_test::Random;

namespace {

using Vec = std::array<double, 3>;

Vec sub(const Vec& a, const Vec& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec cross(const Vec& a, const Vec& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double dot(const Vec& a, const Vec& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

const Vec kLo{-1.0, -0.5, 0.25}, kHi{2.0, 1.5, 1.0};

// The box [kLo, kHi] as 8 vertices and 12 triangles, each wound so that (v1 - v0) x (v2 - v0)
// points out of the box (checked against the face's axis, not assumed).
struct Box {
  std::vector<double> vertices;
  std::vector<int64_t> triangles;
};

Box box() {
  Box b;
  for (int i = 0; i < 8; ++i)
    for (int d = 0; d < 3; ++d) b.vertices.push_back((i >> d & 1) ? kHi[d] : kLo[d]);
  auto vertex = [&](int64_t i) { return Vec{b.vertices[3 * i], b.vertices[3 * i + 1], b.vertices[3 * i + 2]}; };
  for (int axis = 0; axis < 3; ++axis) {
    for (int side = 0; side < 2; ++side) {
      const int u = (axis + 1) % 3, v = (axis + 2) % 3;
      auto corner = [&](int a, int c) { return int64_t((side << axis) | (a << u) | (c << v)); };
      const int64_t quad[4] = {corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)};
      for (const auto& tri :
           {std::array<int64_t, 3>{quad[0], quad[1], quad[2]}, std::array<int64_t, 3>{quad[0], quad[2], quad[3]}}) {
        Vec outward{0, 0, 0};
        outward[axis] = side ? 1.0 : -1.0;
        const Vec n = cross(sub(vertex(tri[1]), vertex(tri[0])), sub(vertex(tri[2]), vertex(tri[0])));
        const bool flip = dot(n, outward) < 0;
        b.triangles.insert(b.triangles.end(), {tri[0], flip ? tri[2] : tri[1], flip ? tri[1] : tri[2]});
      }
    }
  }
  return b;
}

// The slab method: the distance along o + t d at which the ray first meets the box's surface
// at t > 0 (+inf on a miss), and the outward normal of the face it meets there.
struct SlabHit {
  double t = std::numeric_limits<double>::infinity();
  Vec normal{0, 0, 0};
};

SlabHit slab(const Vec& o, const Vec& d) {
  double t_in = -std::numeric_limits<double>::infinity(), t_out = std::numeric_limits<double>::infinity();
  int axis_in = -1, axis_out = -1;
  for (int a = 0; a < 3; ++a) {
    if (d[a] == 0) {
      if (o[a] < kLo[a] || o[a] > kHi[a]) return {};
      continue;
    }
    const double t1 = (kLo[a] - o[a]) / d[a], t2 = (kHi[a] - o[a]) / d[a];
    if (std::min(t1, t2) > t_in) t_in = std::min(t1, t2), axis_in = a;
    if (std::max(t1, t2) < t_out) t_out = std::max(t1, t2), axis_out = a;
  }
  SlabHit hit;
  if (t_out < std::max(t_in, 0.0)) return hit;
  const bool inside = t_in <= 0;
  const int axis = inside ? axis_out : axis_in;
  hit.t = inside ? t_out : t_in;
  // entering, the face faces the ray (outward = -sign d); leaving, it faces away (+sign d)
  hit.normal[axis] = (d[axis] > 0) == inside ? 1.0 : -1.0;
  return hit;
}

Vec random_point_in(Random& rng, double margin) {
  return {rng.uniform(kLo[0] + margin, kHi[0] - margin), rng.uniform(kLo[1] + margin, kHi[1] - margin),
          rng.uniform(kLo[2] + margin, kHi[2] - margin)};
}

// Rays from outside aimed at points well inside (hits away from edges), rays from inside the
// box, and rays aimed away from it (misses).
std::vector<double> rays(Random& rng, size_t n) {
  std::vector<double> out;
  for (size_t i = 0; i < n; ++i) {
    Vec origin, direction;
    const int kind = static_cast<int>(i % 3);
    if (kind == 1) {
      origin = random_point_in(rng, 0.05);
      direction = {rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)};
    } else {
      const Vec centre{0.5 * (kLo[0] + kHi[0]), 0.5 * (kLo[1] + kHi[1]), 0.5 * (kLo[2] + kHi[2])};
      Vec away{rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)};
      const double scale = 6.0 / std::sqrt(dot(away, away));
      origin = {centre[0] + scale * away[0], centre[1] + scale * away[1], centre[2] + scale * away[2]};
      const Vec aim = random_point_in(rng, 0.05);
      direction = sub(aim, origin);
      if (kind == 2) direction = {-direction[0], -direction[1], -direction[2]};  // pointing away: a miss
      const double length = rng.uniform(0.2, 3.0);  // t counts direction lengths: any length
      for (double& c : direction) c *= length;
    }
    out.insert(out.end(), {origin[0], origin[1], origin[2], direction[0], direction[1], direction[2]});
  }
  return out;
}

gcnet::RaycastScene box_scene() {
  const Box b = box();
  return gcnet::RaycastScene(b.vertices.data(), 8, b.triangles.data(), 12);
}

void box_hits_match_the_slab_method() {
  const gcnet::RaycastScene scene = box_scene();
  Random rng(7);
  const std::vector<double> r = rays(rng, 3000);
  const gcnet::RayHits hits = scene.cast(r.data(), r.size() / 6, 2);
  int hit_count = 0, miss_count = 0;
  for (size_t i = 0; i < r.size() / 6; ++i) {
    const Vec o{r[6 * i], r[6 * i + 1], r[6 * i + 2]}, d{r[6 * i + 3], r[6 * i + 4], r[6 * i + 5]};
    const SlabHit expected = slab(o, d);
    if (std::isinf(expected.t)) {
      ++miss_count;
      CHECK(std::isinf(hits.t_hit[i]) && hits.t_hit[i] > 0);
      CHECK_EQ(hits.triangle[i], int64_t(-1));
      continue;
    }
    ++hit_count;
    CHECK_NEAR(hits.t_hit[i], expected.t, 1e-12 * std::max(1.0, expected.t));
    CHECK(hits.triangle[i] >= 0 && hits.triangle[i] < 12);
    for (int a = 0; a < 3; ++a) CHECK_NEAR(hits.normal[3 * i + a], expected.normal[a], 1e-12);
  }
  CHECK(hit_count >= 1900 && miss_count >= 900);  // both kinds were exercised
}

void a_ray_at_a_known_point_of_a_triangle() {
  const std::vector<double> v{0, 0, 0, 4, 0, 0, 0, 2, 0};
  const std::vector<int64_t> f{0, 1, 2};
  const gcnet::RaycastScene scene(v.data(), 3, f.data(), 1);
  // the point (1, 0.5, 0) (barycentric 0.5, 0.25, 0.25), approached from z = 3 with |d| = 2
  const std::vector<double> ray{1, 0.5, 3, 0, 0, -2, 1, 0.5, -3, 0, 0, 2, 3.5, 1.5, 3, 0, 0, -1};
  const gcnet::RayHits hits = scene.cast(ray.data(), 3, 1);
  CHECK_EQ(hits.t_hit[0], 1.5);  // 3 / 2: exact in binary
  CHECK_EQ(hits.triangle[0], int64_t(0));
  CHECK_EQ(hits.t_hit[1], 1.5);     // the back face is hit too (no culling)
  for (size_t i = 0; i < 2; ++i) {  // (v1 - v0) x (v2 - v0) = +z, whichever side the ray came from
    CHECK_EQ(hits.normal[3 * i], 0.0);
    CHECK_EQ(hits.normal[3 * i + 1], 0.0);
    CHECK_EQ(hits.normal[3 * i + 2], 1.0);
  }
  CHECK(std::isinf(hits.t_hit[2]) && hits.triangle[2] == -1);  // (3.5, 1.5) lies outside the triangle
}

void the_same_hits_at_any_thread_count() {
  const gcnet::RaycastScene scene = box_scene();
  Random rng(11);
  const std::vector<double> r = rays(rng, 2000);
  const gcnet::RayHits one = scene.cast(r.data(), r.size() / 6, 1);
  for (int threads : {2, 4}) {
    const gcnet::RayHits many = scene.cast(r.data(), r.size() / 6, threads);
    CHECK(one.t_hit == many.t_hit);
    CHECK(one.triangle == many.triangle);
    CHECK(one.normal == many.normal);
  }
}

}  // namespace

int main() {
  RUN(box_hits_match_the_slab_method);
  RUN(a_ray_at_a_known_point_of_a_triangle);
  RUN(the_same_hits_at_any_thread_count);
  return gcnet_test::finish();
}
