"""Bad inputs to the kernels (issue 16, items 2, 4, 5 and 6): each used to end the interpreter,
allocate without bound, give a silently wrong answer or a confusing error. Every case here
checks the clear error that names the argument, or the right answer against an independent
numpy oracle.

Cases that used to abort the interpreter (std::terminate from an exception in an OpenMP
region) run in a subprocess, so that a regression fails its test instead of ending the run.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gcnet import estimation, geometry, matching
from gcnet.features import fpfh


def rng_cloud(n=300, seed=0, scale=1.0):
    return np.random.default_rng(seed).random((n, 3)) * scale


def run_python(code: str, timeout: float = 120, memory_gb: float | None = None) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh interpreter; the prelude defines P (300 random points in the
    unit cube) and their normals n. ``memory_gb`` caps its address space, so that a call that
    would allocate without bound fails at once instead of taking the machine's memory."""
    limit = "" if memory_gb is None else (
        "import resource\n"
        f"resource.setrlimit(resource.RLIMIT_AS, ({int(memory_gb * 2**30)}, {int(memory_gb * 2**30)}))\n"
    )
    prelude = limit + textwrap.dedent(
        """
        import numpy as np
        from gcnet import geometry
        from gcnet.features import fpfh
        P = np.random.default_rng(0).random((300, 3))
        n = geometry.estimate_normals(P, 16)
        """
    )
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout
    )


def assert_clean(done: subprocess.CompletedProcess, expected: str = "OK"):
    assert done.returncode == 0, f"exit {done.returncode} (negative: killed by a signal)\n{done.stderr[-3000:]}"
    assert done.stdout.strip().splitlines()[-1] == expected, done.stdout + done.stderr


# --- item 2: huge counts used to abort the interpreter --------------------------------------


def test_normals_with_a_huge_k_use_the_whole_cloud():
    """k = 2**31 (and beyond int64) means every point: each normal is the smallest principal axis
    of the whole cloud (numpy's eigh as the oracle)."""
    done = run_python(
        """
        c = P - P.mean(axis=0)
        axis = np.linalg.eigh(c.T @ c)[1][:, 0]
        for k in (2**31, 2**70):
            got = geometry.estimate_normals(P, k)
            assert np.allclose(np.abs(got @ axis), 1, atol=1e-4), (k, np.abs(got @ axis).min())
        print("OK")
        """
    )
    assert_clean(done)


def test_fpfh_with_a_huge_max_neighbors_keeps_every_neighbour():
    done = run_python(
        """
        (huge,) = fpfh(P, n, 0.3, max_neighbors=2**40)
        (capped,) = fpfh(P, n, 0.3, max_neighbors=len(P))
        (all_,) = fpfh(P, n, 0.3)
        assert np.array_equal(huge, capped)
        assert np.allclose(huge, all_, atol=1e-4), np.abs(huge - all_).max()
        print("OK")
        """
    )
    assert_clean(done)


@pytest.mark.parametrize("search", ["fast", "kpconv"])
def test_radius_neighbors_with_a_width_beyond_64_bits_is_a_memory_error(search):
    """300 x 2**62 entries wrap around to 0 in 64 bits: refused, naming max_neighbors."""
    done = run_python(
        f"""
        try:
            geometry.radius_neighbors(P, P, 0.1, 2**62, search={search!r})
        except MemoryError as e:
            assert "max_neighbors" in str(e), str(e)
            print("OK")
        """
    )
    assert_clean(done)


def test_ppf_with_a_huge_k_is_a_memory_error():
    done = run_python(
        """
        try:
            geometry.ppf(P, n, 0.2, 2**62)
        except MemoryError as e:
            assert "k=" in str(e) and "smaller k" in str(e), str(e)
            print("OK")
        """
    )
    assert_clean(done)


def test_a_large_but_affordable_width_still_pads():
    """A max_neighbors above the cloud's size is honoured as the width (rows padded), and the
    neighbours are the brute-force ones."""
    P = rng_cloud(60)
    idx = geometry.radius_neighbors(P, P, 0.3, 1000)
    assert idx.shape == (60, 1000)
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    for i in range(60):
        got = idx[i][idx[i] != 60]
        assert set(got.tolist()) == set(np.flatnonzero(d[i] <= 0.3).tolist())
    assert (idx[:, 60:] == 60).all()


# --- item 4: memory amplification ------------------------------------------------------------


def test_pyramid_levels_are_bounded():
    """num_levels=2**31 used to build lists of 2**31 entries before the native call (run under a
    3 GB cap, so the old behaviour fails at once)."""
    done = run_python(
        """
        import time
        start = time.perf_counter()
        for levels in (2**31, 33):
            try:
                geometry.kpconv_pyramid(P, None, 0.05, levels, 2.5)
            except ValueError as e:
                assert str(e).startswith("num_levels"), str(e)
            else:
                raise AssertionError(levels)
        assert time.perf_counter() - start < 5
        print("OK")
        """,
        memory_gb=3,
    )
    assert_clean(done)
    P = rng_cloud()
    # a coarsest conv radius beyond float32's reach names the arguments that make it
    with pytest.raises(ValueError, match="first_voxel .* conv_radius .* num_levels"):
        geometry.kpconv_pyramid(P, None, 1e10, 8, 2.5)
    assert geometry.kpconv_pyramid(P, None, 0.05, 32, 2.5).num_levels == 32


@pytest.mark.parametrize("search", ["fast", "kpconv"])
def test_a_radius_taking_in_the_whole_cloud_is_refused_before_allocating(search):
    """40k points within one radius of each other: 1.6e9 entries, 6.4 GB of indices. Refused
    from a sample of the queries, within seconds and under a 3 GB cap on the process (the full
    search alone would take longer, the lists far more memory)."""
    done = run_python(
        rf"""
        import re, time
        Q = np.random.default_rng(1).random((40_000, 3)).astype(np.float32)
        start = time.perf_counter()
        try:
            geometry.radius_neighbors(Q, Q, 10.0, search={search!r})
        except MemoryError as e:
            assert re.search(r"1\.6e\+09 entries.*max_neighbors", str(e)), str(e)
        else:
            raise AssertionError("no MemoryError")
        assert time.perf_counter() - start < 10
        # the same radius with a cap is an ordinary call
        idx = geometry.radius_neighbors(Q[:2000], Q[:2000], 10.0, 8, search={search!r})
        assert idx.shape == (2000, 8) and (idx != 2000).all()
        print("OK")
        """,
        memory_gb=3,
    )
    assert_clean(done)


# --- item 5: silently wrong results ----------------------------------------------------------


def voting_inputs(seed=0, n=50):
    rng = np.random.default_rng(seed)
    levels = [rng.random((n, 8)).astype(np.float32) for _ in range(3)]
    points = rng.random((n, 3))
    return levels, points


def test_consistent_voting_refuses_nan_target_points():
    levels, points = voting_inputs()
    corr, _ = matching.consistent_voting(levels, levels, points, points, 0.01)
    assert len(corr) == 50  # identical descriptors: every sample agrees with itself
    bad = points.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="target_points"):
        matching.consistent_voting(levels, levels, points, bad, 0.01)
    with pytest.raises(ValueError, match="source_points"):
        matching.consistent_voting(levels, levels, bad, points, 0.01)


def plane_pair(seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.random((400, 2))
    target = np.column_stack([xy, 0.1 * np.sin(4 * xy[:, 0]) + 0.1 * np.cos(3 * xy[:, 1])])
    normals = geometry.estimate_normals(target, 16)
    return target, normals


def test_icp_refuses_nan_normals_and_non_rigid_initial_poses():
    target, normals = plane_pair()
    bad = normals.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="target_normals"):
        estimation.icp_point_to_plane(target, target, bad)
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="initial"):
        estimation.icp_point_to_plane(target, target, normals, initial=scaled)
    # a rigid initial pose near the truth converges back to the identity
    T0 = np.eye(4)
    T0[:3, 3] = (0.01, -0.005, 0.0)
    result = estimation.icp_point_to_plane(target, target, normals, initial=T0, inlier_threshold=0.05)
    assert result.converged
    np.testing.assert_allclose(result.transformation, np.eye(4), atol=2e-3)
    R = result.transformation[:3, :3]
    assert abs(np.linalg.det(R) - 1) < 1e-6


HUGE = 1e39  # beyond float32's range (3.4e38)


def test_coordinates_beyond_float32_are_refused_by_every_kernel():
    P = rng_cloud()
    far = P * HUGE
    with pytest.raises(ValueError, match="supports: coordinates reach"):
        geometry.knn(far, far, 4)
    with pytest.raises(ValueError, match="supports: coordinates reach"):
        geometry.radius_neighbors(far, far, 0.1)
    with pytest.raises(ValueError, match="supports: coordinates reach"):
        geometry.radius_neighbors(far, far, 0.1, search="kpconv")
    with pytest.raises(ValueError, match="points: coordinates reach"):
        geometry.estimate_normals(far, 8)
    with pytest.raises(ValueError, match="source: coordinates reach"):
        estimation.fit_rigid(far, far)
    corr = np.stack([np.arange(300), np.arange(300)], axis=1)
    with pytest.raises(ValueError, match="source: coordinates reach"):
        estimation.ransac(far, far, corr, 0.05)
    # queries far from the supports they are searched against
    with pytest.raises(ValueError, match="queries: coordinates reach"):
        geometry.knn(P + np.array([1e13, 0, 0]), P, 1)


def test_large_offsets_and_extents_within_float32_still_work():
    """1e9 across (within 1e12): knn equals the brute force; a cloud 1e20 from the origin but
    small is re-centred and fine."""
    P = rng_cloud(200, seed=2) * 1e9
    idx, dist = geometry.knn(P, P, 3)
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.testing.assert_allclose(dist, np.sort(d, axis=1)[:, :3], rtol=1e-5, atol=1e3)
    Q = rng_cloud(200, seed=3) + 1e20
    idx = geometry.radius_neighbors(Q, Q, 1e5)  # every point within 1e5 of every other
    assert idx.shape == (200, 200) and (idx != 200).all()


def test_radius_beyond_float32_is_refused_and_a_large_one_works():
    P = rng_cloud()
    for call in (
        lambda: geometry.radius_neighbors(P, P, 1e100),
        lambda: geometry.radius_neighbors(P, P, 1e100, search="kpconv"),
        lambda: geometry.estimate_normals(P, 8, radius=1e100),
    ):
        with pytest.raises(ValueError, match="radius must be at most"):
            call()
    n = geometry.estimate_normals(P, 8)
    with pytest.raises(ValueError, match="radius must be at most"):
        geometry.ppf(P, n, 1e100, 4)
    with pytest.raises(ValueError, match="radii must be at most"):
        fpfh(P, n, 1e100)
    corr = np.stack([np.arange(300), np.arange(300)], axis=1)
    with pytest.raises(ValueError, match="inlier_threshold must be at most"):
        estimation.ransac(P, P, corr, 1e100)
    # 1e11 is allowed: every point neighbours every other, nearest first
    idx, dist = geometry.radius_neighbors(P, P, 1e11, return_distances=True)
    assert idx.shape == (300, 300)
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.testing.assert_allclose(dist, np.sort(d, axis=1), atol=1e-5)


def test_grid_subsample_voxels_beyond_float32():
    """KPConv's cells are float32: a voxel of 1e100 was reported as "too small"; the origin grid
    (float64) takes it, one voxel holding the whole cloud."""
    P = rng_cloud()
    with pytest.raises(ValueError, match="voxel_size must be at most"):
        geometry.grid_subsample(P, 1e100, cells="kpconv")
    out = geometry.grid_subsample(P, 1e100)
    np.testing.assert_allclose(out.points, P.mean(axis=0, keepdims=True), rtol=1e-12)


def brute_nearest(q, r):
    d = np.linalg.norm(q[:, None, :].astype(np.float64) - r[None].astype(np.float64), axis=2)
    return d.argmin(axis=1), d.min(axis=1)


@pytest.mark.parametrize("scale", [1e20, 1e-30, 1e39])
def test_nearest_features_at_any_finite_scale(scale):
    """Descriptors scaled by 1e20 used to overflow float32 squared distances to inf (every
    match index 0); float64 descriptors beyond float32's range were refused as infinite."""
    rng = np.random.default_rng(4)
    q, r = rng.random((40, 33)), rng.random((70, 33))
    dtype = np.float64 if scale > 1e38 or scale < 1e-38 else np.float32
    qs, rs = (q * scale).astype(dtype), (r * scale).astype(dtype)
    expected_idx, expected_dist = brute_nearest(q, r)
    idx, dist = matching.nearest_features(qs, rs)
    np.testing.assert_array_equal(idx, expected_idx)
    if scale < 1e38:  # distances of 1e39 do not fit the float32 result
        np.testing.assert_allclose(dist / scale, expected_dist, rtol=1e-4)
    corr = matching.match_features(qs, rs, mutual=True)
    assert len(corr) and (corr[:, 1] == expected_idx[corr[:, 0]]).all()


def test_consistent_voting_at_a_huge_descriptor_scale():
    """Descriptors times 1e21 vote as the unscaled ones do (their squared distances used to
    overflow float32 to inf, so every match went to target row 0)."""
    rng = np.random.default_rng(5)
    target = [rng.random((60, 33)).astype(np.float32) for _ in range(3)]
    source = [t + rng.normal(0, 0.02, t.shape).astype(np.float32) for t in target]
    points = rng.random((60, 3))
    plain, _ = matching.consistent_voting(source, target, points, points, 0.01)
    assert len(plain) > 30 and (plain[:, 0] == plain[:, 1]).mean() > 0.9
    big = np.float32(1e21)
    got, _ = matching.consistent_voting([f * big for f in source], [f * big for f in target], points, points, 0.01)
    np.testing.assert_array_equal(got, plain)


def test_fit_rigid_with_huge_weights_equals_unit_weights():
    rng = np.random.default_rng(6)
    src = rng.random((30, 3))
    angle = 0.3
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    tgt = src @ R.T + (1.0, 2.0, 3.0)
    T = estimation.fit_rigid(src, tgt, np.full(30, 1e39))
    assert T is not None
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-5)
    np.testing.assert_allclose(T[:3, 3], (1.0, 2.0, 3.0), atol=1e-5)


# --- item 6: confusing errors ----------------------------------------------------------------


class GradTensor:
    """What a torch tensor that requires grad looks like to numpy: no __array__ view
    (np.asarray raises RuntimeError), but detach().cpu().numpy() works."""

    def __init__(self, array):
        self._array = np.asarray(array)

    def __array__(self, *args, **kwargs):
        raise RuntimeError("Can't call numpy() on Tensor that requires grad. Use tensor.detach().numpy() instead.")

    def detach(self):
        return self

    def cpu(self):
        return self

    def numpy(self):
        return self._array


def test_matching_detaches_tensors_that_require_grad():
    rng = np.random.default_rng(7)
    q, r = rng.random((20, 16)).astype(np.float32), rng.random((30, 16)).astype(np.float32)
    expected = matching.nearest_features(q, r)
    got = matching.nearest_features(GradTensor(q), GradTensor(r))
    np.testing.assert_array_equal(got[0], expected[0])
    levels, points = voting_inputs()
    a, _ = matching.consistent_voting([GradTensor(f) for f in levels], levels, GradTensor(points), points, 0.01)
    assert len(a) == 50


def test_matching_with_real_torch_tensors_that_require_grad():
    torch = pytest.importorskip("torch")
    q = torch.rand(20, 16, requires_grad=True)
    r = torch.rand(30, 16, requires_grad=True)
    idx, _ = matching.nearest_features(q, r)
    np.testing.assert_array_equal(idx, brute_nearest(q.detach().numpy(), r.detach().numpy())[0])
    corr = matching.match_features(q, r, mutual=True)
    assert corr.shape[1] == 2


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda P: geometry.knn(P, P, 2**64), "k"),
        (lambda P: geometry.radius_neighbors(P, P, 0.1, 2**64), "max_neighbors"),
        (lambda P: geometry.ppf(P, geometry.estimate_normals(P, 8), 0.1, 2**64), "k"),
        (lambda P: geometry.knn(P, P, 4, num_threads=2**31), "num_threads"),
        (lambda P: geometry.estimate_normals(P, 8, num_threads=2**31), "num_threads"),
        (lambda P: geometry.grid_subsample(P, 0.1, num_threads=2**64), "num_threads"),
        (lambda P: geometry.knn(P, P, 4, [2**64], [300]), "query_lengths"),
        (lambda P: geometry.estimate_normals(P, 8, lengths=np.array([2**63 + 5], dtype=np.uint64)), "lengths"),
        (lambda P: matching.nearest_features(P, P, num_threads=2**31), "num_threads"),
        (lambda P: estimation.ransac(P, P, np.stack([np.arange(300)] * 2, 1), 0.05, max_iterations=2**64),
         "max_iterations"),
        (lambda P: geometry.kpconv_pyramid(P, None, 0.05, 2, 2.5, [2**64, None]), "neighbor_limits"),
    ],
)
def test_out_of_range_integers_name_the_argument(call, name):
    """Integers beyond int64 (or a thread count no machine has) used to reach pybind11 and come
    back as its "incompatible function arguments" dump."""
    P = rng_cloud()
    with pytest.raises(ValueError) as info:
        call(P)
    message = str(info.value)
    assert message.startswith(name) or f"{name}=" in message, message
    assert "incompatible function arguments" not in message


def test_a_thread_count_within_bounds_still_works():
    P = rng_cloud()
    np.testing.assert_array_equal(geometry.knn(P, P, 4, num_threads=1)[0], geometry.knn(P, P, 4, num_threads=3)[0])


@pytest.mark.parametrize("value", [float("nan"), -1.0, 0.0, 2.0, 1.0000001])
def test_ransac_refuses_edge_ratios_outside_the_unit_interval(value):
    P = rng_cloud()
    corr = np.stack([np.arange(300), np.arange(300)], axis=1)
    with pytest.raises(ValueError, match="edge_ratio must be in \\(0, 1\\]"):
        estimation.ransac(P, P, corr, 0.05, edge_ratio=value)


@pytest.mark.parametrize("value", [float("nan"), 0.0, 1.0])
def test_ransac_refuses_confidences_outside_the_open_unit_interval(value):
    P = rng_cloud()
    corr = np.stack([np.arange(300), np.arange(300)], axis=1)
    with pytest.raises(ValueError, match="confidence must be in \\(0, 1\\)"):
        estimation.ransac(P, P, corr, 0.05, confidence=value)


def test_ransac_with_edge_ratio_one_recovers_a_known_motion():
    """edge_ratio = 1 (equal edge lengths within twice the threshold) keeps exact
    correspondences under a rigid motion: the pose is found."""
    rng = np.random.default_rng(8)
    src = rng.random((200, 3))
    angle = 0.5
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    tgt = src @ R.T + (0.3, -0.2, 0.1)
    corr = np.stack([np.arange(200), np.arange(200)], axis=1)
    corr[:40, 1] = rng.permutation(200)[:40]  # 20 % outliers
    result = estimation.ransac(src, tgt, corr, 0.01, edge_ratio=1.0, seed=1)
    assert result.converged
    np.testing.assert_allclose(result.transformation[:3, :3], R, atol=1e-4)
