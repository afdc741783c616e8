#pragma once
// Closest-hit ray casting against a triangle mesh: a bounding volume hierarchy built once over
// the triangles, then queried by many rays in parallel. It replaces Open3D's RaycastingScene for
// the synthetic scans (gcnet.data.synthetic), so they need no Open3D.
//
// Everything is float64. The ray-triangle test is watertight (Woop, Benthin and Wald, "Watertight
// ray/triangle intersection", JCGT 2013): a ray through an edge or vertex shared by two triangles
// hits at least one of them, never slips between. Both faces of a triangle are hit (no culling);
// zero-area triangles are never hit. Each ray is traced alone, so the hits do not depend on the
// thread count; equal distances go to the lowest triangle index.

#include <cstddef>
#include <cstdint>
#include <vector>

namespace gcnet {

struct RayHits {
  std::vector<double> t_hit;      // (N,) hit distance in units of the ray direction's length; +inf on a miss
  std::vector<int64_t> triangle;  // (N,) index of the hit triangle; -1 on a miss
  std::vector<double> normal;     // (N, 3) unit normal of the hit triangle, (v1 - v0) x (v2 - v0); 0 on a miss
};

class RaycastScene {
 public:
  // vertices: (V, 3) row-major, finite; triangles: (F, 3) row-major indices into vertices,
  // F >= 1. Both are copied (the hierarchy stores its triangles in its own order).
  RaycastScene(const double* vertices, size_t num_vertices, const int64_t* triangles, size_t num_triangles);

  // rays: (N, 6) row-major (origin, direction), finite, with non-zero directions (T = float or
  // double; float rays are widened exactly). Hits at distances t > 0 only.
  template <class T>
  RayHits cast(const T* rays, size_t num_rays, int num_threads) const;

  size_t num_triangles() const { return triangle_ids_.size(); }
  size_t num_nodes() const { return nodes_.size(); }

 private:
  // An inner node of the flattened hierarchy with up to four children (their boxes side by
  // side, so that one ray tests all four at once). Boxes are rounded outwards to float; an
  // unused slot has an empty box (+inf..-inf), which no ray enters.
  struct Node {
    float lo[3][4];  // [axis][child]
    float hi[3][4];
    uint32_t child[4];  // an inner child's node index, or a leaf child's first triangle
    uint32_t count[4];  // a leaf child's number of triangles (> 0); 0 for an inner child
  };
  static_assert(sizeof(Node) == 128, "a node is two cache lines");
  struct Triangle {
    double v[3][3];  // vertex coordinates, copied so that a leaf's triangles sit together
  };

  template <class T>
  void trace(const T* ray, double& t_best, int64_t& hit) const;

  std::vector<Node> nodes_;            // nodes_[0] is the root
  std::vector<Triangle> triangles_;    // hierarchy order
  std::vector<int64_t> triangle_ids_;  // hierarchy order -> caller's triangle index
  std::vector<double> normals_;        // (F, 3) caller's order
};

}  // namespace gcnet
