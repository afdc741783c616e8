// The binned Darboux pair features (features/pair_features.hpp): the AVX2 form gives the
// portable loop's bins and tie flags bit for bit, at every count around its 8-lane blocks; both
// give the bins of Open3D's ComputePairFeatures evaluated in double with std::atan2 wherever
// the value is not within rounding of a bin edge; constructed ties are flagged, and degenerate
// pairs (coincident points, a normal along the joining line) get the zero feature's bins.

#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "check.hpp"
#include "gcnet/features/pair_features.hpp"
#include "random_data.hpp"

namespace {

using gcnet::pair_features::kBins;
using Vec = std::array<double, 3>;

double dot(const Vec& a, const Vec& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec cross(const Vec& a, const Vec& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}

// Open3D's ComputePairFeatures (theta, alpha, phi) in double, as bin positions: the value
// scaled to bins, before flooring.
std::array<double, 3> oracle_positions(const Vec& p1, const Vec& n1, const Vec& p2, const Vec& n2) {
  Vec d{p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]};
  const double len = std::sqrt(dot(d, d));
  std::array<double, 3> f{0, 0, 0};  // theta, alpha, phi
  if (len > 0) {
    Vec u = n1, o = n2;
    const double a1 = dot(n1, d) / len, a2 = dot(n2, d) / len;
    double phi = a1;
    if (std::acos(std::fabs(a1)) > std::acos(std::fabs(a2))) {
      u = n2, o = n1;
      d = {-d[0], -d[1], -d[2]};
      phi = -a2;
    }
    Vec v = cross(d, u);
    const double vn = std::sqrt(dot(v, v));
    if (vn > 0) {
      v = {v[0] / vn, v[1] / vn, v[2] / vn};
      const Vec w = cross(u, v);
      f = {std::atan2(dot(w, o), dot(u, o)), dot(v, o), phi};
    }
  }
  const double pi = 3.14159265358979323846;
  return {kBins * (f[0] + pi) / (2 * pi), kBins * (f[1] + 1) * 0.5, kBins * (f[2] + 1) * 0.5};
}

int clamp_bin(double position) { return std::min(kBins - 1, std::max(0, static_cast<int>(std::floor(position)))); }

Vec unit(gcnet_test::Random& rng) {
  Vec v{rng.normal(), rng.normal(), rng.normal()};
  const double n = std::sqrt(dot(v, v));
  return {v[0] / n, v[1] / n, v[2] / n};
}

struct Pairs {
  float p1[3], n1[3];
  std::vector<float> x, y, z, nx, ny, nz;
};

// p1 at a random place with a random normal, and `count` neighbours; the first few are
// constructed: a coincident point, a tie (|n1 . d| == |n2 . d| with different normals), and a
// normal along the joining line on both sides (no frame: the zero feature).
Pairs make_pairs(gcnet_test::Random& rng, size_t count) {
  Pairs s;
  const Vec p{rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)}, n = unit(rng);
  for (int k = 0; k < 3; ++k) s.p1[k] = static_cast<float>(p[k]), s.n1[k] = static_cast<float>(n[k]);
  for (size_t j = 0; j < count; ++j) {
    const Vec q = unit(rng), m = unit(rng);
    const double r = rng.uniform(0.01, 0.3);
    s.x.push_back(s.p1[0] + static_cast<float>(r * q[0]));
    s.y.push_back(s.p1[1] + static_cast<float>(r * q[1]));
    s.z.push_back(s.p1[2] + static_cast<float>(r * q[2]));
    s.nx.push_back(static_cast<float>(m[0]));
    s.ny.push_back(static_cast<float>(m[1]));
    s.nz.push_back(static_cast<float>(m[2]));
  }
  if (count > 3) {
    // the normal of p1 (0.6, 0, 0.8), the neighbour straight along +x: both sides see 0.6 dx
    s.n1[0] = 0.6f, s.n1[1] = 0.0f, s.n1[2] = 0.8f;
    s.x[0] = s.p1[0], s.y[0] = s.p1[1], s.z[0] = s.p1[2];  // coincident
    s.x[1] = s.p1[0] + 0.125f, s.y[1] = s.p1[1], s.z[1] = s.p1[2];
    s.nx[1] = 0.6f, s.ny[1] = 0.0f, s.nz[1] = -0.8f;               // the tie
    s.x[2] = s.p1[0], s.y[2] = s.p1[1], s.z[2] = s.p1[2] + 0.25f;  // along z, n2 too: no frame
    s.nx[2] = 0.0f, s.ny[2] = 0.0f, s.nz[2] = 1.0f;
    s.x[3] = s.p1[0] + 0.25f, s.y[3] = s.p1[1], s.z[3] = s.p1[2];
    s.nx[3] = 1.0f, s.ny[3] = 0.0f, s.nz[3] = 0.0f;  // n2 along the line, n1 not: frame on n2, cross is 0
  }
  return s;
}

void simd_equals_scalar_and_open3d() {
  gcnet_test::Random rng(5);
  size_t compared = 0;
  for (size_t count = 0; count <= 64; ++count)
    for (int trial = 0; trial < 8; ++trial) {
      const Pairs s = make_pairs(rng, count);
      std::vector<int32_t> t(count), a(count), f(count), tie(count), t0(count), a0(count), f0(count), tie0(count);
      gcnet::pair_features::pair_feature_bins(s.p1, s.n1, s.x.data(), s.y.data(), s.z.data(), s.nx.data(), s.ny.data(),
                                              s.nz.data(), count, t.data(), a.data(), f.data(), tie.data());
      gcnet::pair_features::pair_feature_bins_scalar(s.p1, s.n1, s.x.data(), s.y.data(), s.z.data(), s.nx.data(),
                                                     s.ny.data(), s.nz.data(), 0, count, t0.data(), a0.data(),
                                                     f0.data(), tie0.data());
      CHECK(t == t0);
      CHECK(a == a0);
      CHECK(f == f0);
      CHECK(tie == tie0);
      const Vec p1{s.p1[0], s.p1[1], s.p1[2]}, n1{s.n1[0], s.n1[1], s.n1[2]};
      for (size_t j = 0; j < count; ++j) {
        const std::array<double, 3> pos =
            oracle_positions(p1, n1, {s.x[j], s.y[j], s.z[j]}, {s.nx[j], s.ny[j], s.nz[j]});
        const int32_t got[3] = {t[j], a[j] - kBins, f[j] - 2 * kBins};
        for (int k = 0; k < 3; ++k) {
          // fast_atan2 (1e-5 rad) and float32 move a value by well under 1e-3 of a bin
          if (std::fabs(pos[k] - std::round(pos[k])) < 1e-3) continue;
          ++compared;
          CHECK_EQ(got[k], clamp_bin(pos[k]));
        }
      }
      if (count > 3) {
        CHECK_EQ(tie[1], -1);
        for (size_t j : {size_t{0}, size_t{2}, size_t{3}}) {  // no frame: the zero feature
          CHECK_EQ(t[j], kBins / 2);
          CHECK_EQ(a[j], kBins + kBins / 2);
          CHECK_EQ(f[j], 2 * kBins + kBins / 2);
        }
      }
    }
  CHECK(compared > 20000);  // the oracle was consulted, not skipped
}

}  // namespace

int main() {
  RUN(simd_equals_scalar_and_open3d);
  return gcnet_test::finish();
}
