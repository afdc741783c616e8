"""The native ray caster (gcnet.data._raycast) against a brute-force numpy oracle and closed forms,
and the primitive tessellations (gcnet.data._primitives) the synthetic scenes are built from."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gcnet.data import _primitives
from gcnet.data._meshes import MeshBuilder
from gcnet.data._raycast import RaycastScene
from gcnet.transforms import random_rotation

# --------------------------------------------------------------------------------------------
# oracle


def ray_triangle(rays, v):
    """Where every ray (R, 6) meets the plane of every triangle (v: (F, 3, 3)), as (R, F)
    arrays ``(t, |cos| between ray and normal, smallest barycentric coordinate of the point)``;
    t is +inf for a zero-area triangle or a ray parallel to its plane. Plain float64 numpy:
    the barycentric coordinate of p opposite vertex k is (p - v[k+1]) . (n x e_k) / |n|^2,
    e_k = v[k+2] - v[k+1], linear in t along a ray."""
    o, d = rays[:, :3], rays[:, 3:]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # (F, 3)
    area2 = np.sum(n * n, axis=1)
    nd = d @ n.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.sum(v[:, 0] * n, axis=1) - o @ n.T) / nd
        cos = np.abs(nd) / np.sqrt(area2 * np.sum(d * d, axis=1)[:, None])
        bary = np.full(t.shape, np.inf)
        for k in range(3):
            m = np.cross(n, v[:, (k + 2) % 3] - v[:, (k + 1) % 3]) / area2[:, None]
            bary = np.minimum(bary, o @ m.T + t * (d @ m.T) - np.sum(v[:, (k + 1) % 3] * m, axis=1))
    degenerate = (area2 == 0)[None, :] | (nd == 0) | ~np.isfinite(t) | np.isnan(bary)
    return np.where(degenerate, np.inf, t), np.where(degenerate, 0.0, cos), np.where(degenerate, -np.inf, bary)


def brute_force(vertices, triangles, rays, margin: float, min_cos: float = 0.0) -> np.ndarray:
    """(N,) closest hit distance of every ray against every triangle, +inf on a miss (float64).

    A triangle counts when the ray meets its plane at t > margin, at least ``min_cos`` away
    from grazing, at a point whose barycentric coordinates are all >= ``margin``: a positive
    margin gives the hits that must be found, a negative one every hit a correct caster may
    report (rounding decides the rays near edges).
    """
    t, cos, bary = ray_triangle(np.asarray(rays, dtype=np.float64), np.asarray(vertices, dtype=np.float64)[triangles])
    return np.where((t > margin) & (cos >= min_cos) & (bary >= margin), t, np.inf).min(axis=1)


# A ray within about 1e-6 rad of a triangle's plane meets it (if at all) along a segment, where
# its hit distance is ill-conditioned: such hits are only checked to be on that triangle's plane.
GRAZING = 1e-6


def check_against_oracle(vertices, triangles, rays, hits, tol: float = 1e-9):
    """Every hit on the triangle it names (whose normal it returns), no farther than any plain
    hit and no nearer than any possible one; misses only where no triangle is plainly hit."""
    must = brute_force(vertices, triangles, rays, margin=1e-7, min_cos=1e-3)
    may = brute_force(vertices, triangles, rays, margin=-1e-7)
    t = hits.t_hit
    assert t.dtype == np.float64 and hits.triangle.dtype == np.int64 and hits.normal.dtype == np.float64
    hit = np.isfinite(t)
    assert not (~hit & np.isfinite(must)).any(), "a miss where a triangle is plainly hit"
    plain = hit & np.isfinite(must)
    assert (t[plain] <= must[plain] + tol * (1 + must[plain])).all(), "a farther hit than the closest"
    assert (hits.triangle[~hit] == -1).all() and (hits.normal[~hit] == 0).all()
    rows = np.flatnonzero(hit)
    if not len(rows):
        return
    named, column = np.unique(hits.triangle[rows], return_inverse=True)
    own_t, own_cos, own_bary = (a[np.arange(len(rows)), column] for a in ray_triangle(rays[rows], vertices[triangles[named]]))
    v = np.asarray(vertices, dtype=np.float64)[triangles[hits.triangle[rows]]]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(hits.normal[rows], n, atol=1e-12)
    point = rays[rows, :3] + t[rows, None] * rays[rows, 3:]
    off_plane = np.abs(np.sum((point - v[:, 0]) * n, axis=1))
    assert (off_plane <= tol * (1 + np.abs(point).max(axis=1))).all(), "a hit off the named triangle's plane"
    steep = own_cos >= GRAZING
    np.testing.assert_allclose(t[rows][steep], own_t[steep], rtol=tol, atol=tol)
    assert (own_bary[steep] >= -1e-7).all(), "a hit outside the named triangle"
    near = t[rows][steep] >= may[rows][steep] - tol * (1 + np.abs(may[rows][steep]))
    assert near.all(), "a hit nearer than any triangle"


def rays_from(origins, directions) -> np.ndarray:
    origins = np.broadcast_to(np.asarray(origins, dtype=np.float64), np.shape(directions))
    return np.ascontiguousarray(np.concatenate([origins, directions], axis=1))


def cube():
    return _primitives.box((2.0, 2.0, 2.0))  # [-1, 1]^3


# --------------------------------------------------------------------------------------------
# the caster against the oracle

coords = st.floats(-4, 4, allow_nan=False, allow_subnormal=False, width=64)


@st.composite
def soups(draw):
    """Random triangle soups (shared vertices, repeated and degenerate triangles included) and rays."""
    nv = draw(st.integers(3, 24))
    vertices = draw(hnp.arrays(np.float64, (nv, 3), elements=coords))
    nf = draw(st.integers(1, 30))
    triangles = draw(hnp.arrays(np.int64, (nf, 3), elements=st.integers(0, nv - 1)))
    nr = draw(st.integers(1, 40))
    origins = draw(hnp.arrays(np.float64, (nr, 3), elements=coords))
    directions = draw(hnp.arrays(np.float64, (nr, 3), elements=st.floats(-2, 2, allow_subnormal=False)))
    directions[np.all(directions == 0, axis=1), 0] = 1.0  # the caster rejects zero directions
    return vertices, triangles, rays_from(origins, directions)


@given(soups())
def test_soups_match_the_oracle(soup):
    vertices, triangles, rays = soup
    check_against_oracle(vertices, triangles, rays, RaycastScene(vertices, triangles).cast(rays))


@given(seed=st.integers(0, 2**32 - 1), parts=st.integers(1, 6))
@pytest.mark.slow
def test_posed_primitives_match_the_oracle(seed, parts):
    # Closed, overlapping parts under random poses: the hierarchy has many levels here.
    rng = np.random.default_rng(seed)
    b = MeshBuilder()
    for _ in range(parts):
        kind, centre, R = rng.integers(0, 5), rng.uniform(-1, 1, 3), random_rotation(rng)
        if kind == 0:
            b.add_box(rng.uniform(0.1, 1.0, 3), centre, R)
        elif kind == 1:
            b.add_cylinder(rng.uniform(0.05, 0.5), rng.uniform(0.1, 1.0), centre, R)
        elif kind == 2:
            b.add_sphere(rng.uniform(0.1, 0.6), centre)
        elif kind == 3:
            b.add_cone(rng.uniform(0.1, 0.5), rng.uniform(0.1, 1.0), centre, R)
        else:
            b.add_torus(rng.uniform(0.2, 0.5), rng.uniform(0.05, 0.15), centre, R)
    vertices, triangles = b.arrays()
    rays = rays_from(rng.uniform(-3, 3, (300, 3)), rng.normal(size=(300, 3)) * rng.uniform(0.1, 3, (300, 1)))
    check_against_oracle(vertices, triangles, rays, b.scene().cast(rays))


def test_many_small_triangles_match_the_oracle():
    # 5,000 scattered triangles: a deep hierarchy whose boxes overlap.
    rng = np.random.default_rng(7)
    centres = rng.uniform(-5, 5, (5000, 1, 3))
    vertices = (centres + rng.normal(scale=0.2, size=(5000, 3, 3))).reshape(-1, 3)
    triangles = np.arange(len(vertices)).reshape(-1, 3)
    rays = rays_from(rng.uniform(-6, 6, (400, 3)), rng.normal(size=(400, 3)))
    hits = RaycastScene(vertices, triangles).cast(rays)
    assert np.isfinite(hits.t_hit).sum() > 100
    check_against_oracle(vertices, triangles, rays, hits)


def test_t_is_in_units_of_the_direction():
    vertices, triangles = cube()
    scene = RaycastScene(vertices, triangles)
    for length in (0.25, 1.0, 8.0):
        hits = scene.cast(rays_from((0.0, 0.0, 5.0), [[0.0, 0.0, -length]]))
        assert hits.t_hit[0] == pytest.approx(4.0 / length, rel=1e-15)
        np.testing.assert_array_equal(hits.normal[0], [0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# closed forms


def test_rays_from_inside_a_box_hit_its_walls():
    rng = np.random.default_rng(3)
    half = np.array([0.7, 1.3, 0.4])
    R, centre = random_rotation(rng), np.array([10.0, -20.0, 3.0])
    vertices, triangles = _primitives.box(2 * half)
    scene = RaycastScene(vertices @ R.T + centre, triangles)
    local_o = rng.uniform(-half, half, (2000, 3)) * 0.99
    local_d = rng.normal(size=(2000, 3))
    local_d[:6] = np.vstack([np.eye(3), -np.eye(3)])  # straight at each face
    hits = scene.cast(rays_from(local_o @ R.T + centre, local_d @ R.T))
    # The exit distance of a ray from inside an axis-aligned box, per axis, the nearest wins.
    with np.errstate(divide="ignore"):
        per_axis = np.where(local_d > 0, (half - local_o) / local_d, np.where(local_d < 0, (-half - local_o) / local_d, np.inf))
    np.testing.assert_allclose(hits.t_hit, per_axis.min(axis=1), rtol=1e-10)
    axis = per_axis.argmin(axis=1)
    expected_normal = np.zeros((2000, 3))
    expected_normal[np.arange(2000), axis] = np.sign(local_d[np.arange(2000), axis])  # outward
    np.testing.assert_allclose(hits.normal, expected_normal @ R.T, atol=1e-12)


def test_rays_through_edges_and_vertices_never_slip_through():
    # From inside a closed surface every ray hits it, including rays aimed exactly at its
    # vertices and edges, where a test that is not watertight lets some through.
    surfaces = [(_primitives.sphere(1.0, 10), (0.01, -0.02, 0.03), True),
                (_primitives.cylinder(0.5, 2.0, 16), (0.01, -0.02, 0.03), True),
                (_primitives.cone(0.5, 1.0, 16), (0.01, -0.02, 0.3), True),
                (cube(), (0.01, -0.02, 0.03), True),
                (_primitives.torus(1.0, 0.3), (1.0, 0.0, 0.0), False)]
    for (vertices, triangles), inside, convex in surfaces:
        edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
        targets = np.concatenate([vertices, vertices[edges].mean(axis=1), vertices[edges].transpose(0, 2, 1) @ [0.3, 0.7]])
        scene = RaycastScene(vertices, triangles)
        for origin in (np.asarray(inside), np.asarray(inside) + [0.001, 0.002, -0.001]):
            hits = scene.cast(rays_from(origin, targets - origin))
            assert np.isfinite(hits.t_hit).all()
            if convex:
                # The target is where the ray leaves. (Inside the torus a ray may only touch
                # the surface at its target, along a silhouette edge, and leave farther on.)
                np.testing.assert_allclose(hits.t_hit, 1.0, rtol=1e-12)


def test_misses_and_rays_starting_past_the_mesh():
    vertices, triangles = cube()
    scene = RaycastScene(vertices, triangles)
    rays = rays_from([[0.0, 0.0, 5.0], [0.0, 0.0, 5.0], [3.0, 0.0, 0.0], [0.0, 0.0, -5.0]],
                     [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    hits = scene.cast(rays)
    assert np.isinf(hits.t_hit).all() and (hits.t_hit > 0).all()
    assert (hits.triangle == -1).all() and (hits.normal == 0).all()
    # Only hits ahead of the origin count: from just behind a face, the face is not hit.
    hits = scene.cast(rays_from([[0.0, 0.0, 1.5]], [[0.0, 0.0, 1.0]]))
    assert np.isinf(hits.t_hit[0])


def test_closest_of_stacked_surfaces_and_ties_go_to_the_lowest_index():
    vertices, triangles = cube()
    # The same cube twice (vertices and triangles copied): every hit ties; the first copy wins.
    twice = RaycastScene(np.vstack([vertices, vertices]), np.vstack([triangles, triangles + 8]))
    rng = np.random.default_rng(0)
    rays = rays_from(rng.uniform(-0.5, 0.5, (500, 3)), rng.normal(size=(500, 3)))
    once = RaycastScene(vertices, triangles).cast(rays)
    both = twice.cast(rays)
    np.testing.assert_array_equal(both.t_hit, once.t_hit)
    np.testing.assert_array_equal(both.triangle, once.triangle)
    # Nested cubes seen from outside: the outer one is hit first.
    nested = RaycastScene(np.vstack([vertices, 2 * vertices]), np.vstack([triangles, triangles + 8]))
    hits = nested.cast(rays_from([[0.0, 0.0, 5.0]], [[0.0, 0.0, -1.0]]))
    assert hits.t_hit[0] == 3.0 and hits.triangle[0] >= 12


def test_same_hits_at_any_thread_count_and_for_float32_rays():
    rng = np.random.default_rng(5)
    vertices, triangles = _primitives.torus(1.0, 0.4, 48, 20)
    scene = RaycastScene(vertices, triangles)
    rays = rays_from(rng.uniform(-2, 2, (20000, 3)), rng.normal(size=(20000, 3)))
    one = scene.cast(rays, num_threads=1)
    for threads in (2, 3, 8):
        again = scene.cast(rays, num_threads=threads)
        for a, b in zip(one, again):
            np.testing.assert_array_equal(a, b)
    rays32 = rays.astype(np.float32)
    for a, b in zip(scene.cast(rays32), scene.cast(rays32.astype(np.float64))):
        np.testing.assert_array_equal(a, b)
    # Strided rows are read after a copy, with the same results.
    wide = np.zeros((len(rays), 8))
    wide[:, :6] = rays
    for a, b in zip(scene.cast(wide[:, :6]), one):
        np.testing.assert_array_equal(a, b)


def test_empty_ray_batch():
    hits = RaycastScene(*cube()).cast(np.zeros((0, 6)))
    assert hits.t_hit.shape == (0,) and hits.triangle.shape == (0,) and hits.normal.shape == (0, 3)


# --------------------------------------------------------------------------------------------
# bad input


def test_bad_meshes_are_errors():
    vertices, triangles = cube()
    with pytest.raises(ValueError, match="vertices"):
        RaycastScene(vertices[:, :2], triangles)
    with pytest.raises(TypeError, match="vertices"):
        RaycastScene(vertices.astype(np.int64), triangles)
    with pytest.raises(ValueError, match="triangles"):
        RaycastScene(vertices, triangles[:, :2])
    with pytest.raises(TypeError, match="triangles"):
        RaycastScene(vertices, triangles.astype(np.float64))
    with pytest.raises(ValueError, match="triangles must not be empty"):
        RaycastScene(vertices, np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="triangles must not be empty"):
        RaycastScene(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    bad = vertices.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="vertices must be finite"):
        RaycastScene(bad, triangles)
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="vertices must be finite"):
        RaycastScene(bad, triangles)
    for index in (8, -1):
        wrong = triangles.copy()
        wrong[5, 2] = index
        with pytest.raises(ValueError, match=r"triangles row 5 refers to vertex"):
            RaycastScene(vertices, wrong)


def test_bad_rays_are_errors():
    scene = RaycastScene(*cube())
    with pytest.raises(ValueError, match="rays"):
        scene.cast(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="rays"):
        scene.cast(np.zeros(6))
    with pytest.raises(TypeError, match="rays"):
        scene.cast(np.zeros((4, 6), dtype=np.int32))
    rays = rays_from(np.zeros((4, 3)), np.ones((4, 3)))
    for value, column in ((np.nan, 0), (np.inf, 4), (0.0, None)):
        bad = rays.copy()
        if column is None:
            bad[2, 3:] = 0.0  # a zero direction
        else:
            bad[2, column] = value
        with pytest.raises(ValueError, match=r"rays must be finite with non-zero directions \(row 2\)"):
            scene.cast(bad)
    with pytest.raises(ValueError, match="num_threads"):
        scene.cast(rays, num_threads=0)


# --------------------------------------------------------------------------------------------
# Open3D as a second opinion (not the only check: the oracle tests above stand alone)


def test_agrees_with_open3d():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(11)
    b = MeshBuilder()
    for _ in range(12):
        b.add_box(rng.uniform(0.2, 1.5, 3), rng.uniform(-3, 3, 3), random_rotation(rng))
        b.add_cylinder(rng.uniform(0.1, 0.5), rng.uniform(0.2, 1.5), rng.uniform(-3, 3, 3), random_rotation(rng))
        b.add_sphere(rng.uniform(0.2, 0.8), rng.uniform(-3, 3, 3))
        b.add_torus(0.5, 0.15, rng.uniform(-3, 3, 3), random_rotation(rng))
    vertices, triangles = b.arrays()
    # float32-exact mesh and rays, so that both casters see the same geometry.
    vertices = vertices.astype(np.float32).astype(np.float64)
    origins = rng.uniform(-5, 5, (50000, 3))
    d = vertices[rng.integers(0, len(vertices), 50000)] + rng.normal(scale=0.1, size=(50000, 3)) - origins
    rays = rays_from(origins, d / np.linalg.norm(d, axis=1, keepdims=True))
    rays = rays.astype(np.float32).astype(np.float64)
    ours = RaycastScene(vertices, triangles).cast(rays)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    theirs = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    t_o3d = theirs["t_hit"].numpy().astype(np.float64)
    both = np.isfinite(ours.t_hit) & np.isfinite(t_o3d)
    assert both.sum() > 30000
    # Open3D's float32 test may miss or take a neighbour at edges: a handful of rays at most.
    assert (np.isfinite(ours.t_hit) != np.isfinite(t_o3d)).mean() < 1e-3
    close = np.abs(ours.t_hit[both] - t_o3d[both]) <= 1e-5
    assert close.mean() > 0.999
    same_triangle = ours.triangle[both] == theirs["primitive_ids"].numpy()[both].astype(np.int64)
    assert same_triangle.mean() > 0.999


# --------------------------------------------------------------------------------------------
# primitive tessellations

PRIMITIVES = {
    "box": lambda: _primitives.box((0.6, 1.0, 1.8)),
    "cylinder": lambda: _primitives.cylinder(0.4, 1.2, 16),
    "cylinder-32": lambda: _primitives.cylinder(0.4, 1.2, 32),
    "cone": lambda: _primitives.cone(0.5, 0.9, 16),
    "sphere": lambda: _primitives.sphere(0.7, 10),
    "sphere-20": lambda: _primitives.sphere(0.7, 20),
    "torus": lambda: _primitives.torus(0.8, 0.25),
}
# (vertices, triangles) as Open3D's factories make them with these resolutions (cylinder: 4
# bands, cone: 1).
COUNTS = {"box": (8, 12), "cylinder": (2 + 16 * 5, 2 * 16 + 2 * 16 * 4), "cylinder-32": (2 + 32 * 5, 2 * 32 + 2 * 32 * 4),
          "cone": (2 + 16, 2 * 16), "sphere": (2 + 20 * 9, 2 * 20 + 2 * 20 * 8),
          "sphere-20": (2 + 40 * 19, 2 * 40 + 2 * 40 * 18), "torus": (24 * 10, 2 * 24 * 10)}


def signed_volume(vertices, triangles) -> float:
    v = vertices[triangles]
    return float(np.einsum("fi,fi->f", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)


@pytest.mark.parametrize("name", list(PRIMITIVES))
def test_primitive_is_closed_and_consistently_wound(name):
    vertices, triangles = PRIMITIVES[name]()
    assert vertices.dtype == np.float64 and triangles.dtype == np.int64
    assert (len(vertices), len(triangles)) == COUNTS[name]
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    as_set = {tuple(e) for e in directed.tolist()}
    # Each directed edge once, and its reverse once: every edge between exactly two triangles,
    # which traverse it in opposite directions (one orientation across the whole surface).
    assert len(as_set) == len(directed)
    assert all((b, a) in as_set for a, b in as_set)
    assert len(np.unique(triangles)) == len(vertices)  # no stray vertex
    euler = len(vertices) - len(directed) // 2 + len(triangles)
    assert euler == (0 if name == "torus" else 2)


def regular_polygon_area(radius, n):
    return n / 2 * radius**2 * np.sin(2 * np.pi / n)


@pytest.mark.parametrize("name, volume", [
    ("box", 0.6 * 1.0 * 1.8),
    ("cylinder", regular_polygon_area(0.4, 16) * 1.2),
    ("cone", regular_polygon_area(0.5, 16) * 0.9 / 3),
])
def test_polyhedral_volume_is_the_closed_form(name, volume):
    # Positive signed volume: the normals point out. Prisms and pyramids have exact volumes.
    assert signed_volume(*PRIMITIVES[name]()) == pytest.approx(volume, rel=1e-12)


@pytest.mark.parametrize("name, smooth_volume", [
    ("sphere-20", 4 / 3 * np.pi * 0.7**3),
    ("torus", 2 * np.pi**2 * 0.8 * 0.25**2),
])
def test_curved_volume_approaches_the_smooth_one(name, smooth_volume):
    volume = signed_volume(*PRIMITIVES[name]())
    assert 0.9 * smooth_volume < volume < smooth_volume  # inscribed: a little less


@pytest.mark.parametrize("name", list(PRIMITIVES))
def test_face_normals_point_outward(name):
    vertices, triangles = PRIMITIVES[name]()
    v = vertices[triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    centroid = v.mean(axis=1)
    if name == "torus":
        # Away from the tube's centre circle.
        ring = centroid.copy()
        ring[:, 2] = 0
        ring *= 0.8 / np.linalg.norm(ring, axis=1, keepdims=True)
        inside = ring
    elif name == "cone":
        inside = np.array([0.0, 0.0, 0.9 / 4])  # any point inside a convex solid works
    else:
        inside = np.zeros(3)
    assert (np.einsum("fi,fi->f", n, centroid - inside) > 0).all()


def test_vertices_lie_on_the_smooth_surfaces():
    v, _ = _primitives.sphere(0.7, 10)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.7, rtol=1e-15)
    v, _ = _primitives.box((0.6, 1.0, 1.8))
    np.testing.assert_array_equal(np.abs(v), np.broadcast_to([0.3, 0.5, 0.9], v.shape))
    v, _ = _primitives.cylinder(0.4, 1.2, 16)
    side = v[2:]
    np.testing.assert_allclose(np.hypot(side[:, 0], side[:, 1]), 0.4, rtol=1e-15)
    np.testing.assert_allclose(np.unique(side[:, 2]), np.linspace(-0.6, 0.6, 5), atol=1e-15)
    np.testing.assert_array_equal(v[:2], [[0, 0, 0.6], [0, 0, -0.6]])
    v, _ = _primitives.cone(0.5, 0.9, 16)
    np.testing.assert_array_equal(v[:2], [[0, 0, 0], [0, 0, 0.9]])
    np.testing.assert_allclose(np.hypot(v[2:, 0], v[2:, 1]), 0.5, rtol=1e-15)
    assert (v[2:, 2] == 0).all()
    v, _ = _primitives.torus(0.8, 0.25)
    np.testing.assert_allclose(np.hypot(np.hypot(v[:, 0], v[:, 1]) - 0.8, v[:, 2]), 0.25, rtol=1e-14)


@pytest.mark.parametrize("name", list(PRIMITIVES))
def test_primitives_match_open3d_factories(name):
    o3d = pytest.importorskip("open3d")
    T = o3d.geometry.TriangleMesh
    theirs = {
        "box": lambda: T.create_box(0.6, 1.0, 1.8).translate((-0.3, -0.5, -0.9)),
        "cylinder": lambda: T.create_cylinder(0.4, 1.2, 16),
        "cylinder-32": lambda: T.create_cylinder(0.4, 1.2, 32),
        "cone": lambda: T.create_cone(0.5, 0.9, 16),
        "sphere": lambda: T.create_sphere(0.7, 10),
        "sphere-20": lambda: T.create_sphere(0.7, 20),
        "torus": lambda: T.create_torus(0.8, 0.25, 24, 10),
    }[name]()
    vertices, triangles = PRIMITIVES[name]()
    v_o3d = np.asarray(theirs.vertices)
    # The same vertex positions (in any order): the same surface up to the box faces' diagonals.
    def key(v):
        return v[np.lexsort(np.round(v, 9).T)]
    np.testing.assert_allclose(key(vertices), key(v_o3d), atol=1e-12)
    assert len(triangles) == len(theirs.triangles)
