"""Synthetic pairs: claimed overlap (re-measured with scipy), realistic density and sensor
geometry, exact ground truth, determinism, and `gcnet synth` writing a readable PairFolder."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gcnet import cli
from gcnet.cli import synth as synth_cli
from gcnet.data import PairFolder, measure_overlap, synthetic


def aligned_distances(source, target, T):
    """Distance of every source point, mapped by T, to its nearest target point (scipy)."""
    moved = source.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return cKDTree(target.astype(np.float64)).query(moved)[0]


def pca_normals(points, k: int = 10):
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))[1][:, :, 0]


def point_to_plane(source, target, T, radius):
    """Median |n . (T p - q)| over the source points within ``radius`` of the target (scipy)."""
    target = target.astype(np.float64)
    moved = source.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    d, j = cKDTree(target).query(moved)
    near = d <= radius
    normals = pca_normals(target)[j[near]]
    return float(np.median(np.abs(np.einsum("ij,ij->i", moved[near] - target[j[near]], normals))))


# Few, small pairs: each is generated once per session (about a second for indoor, less for the rest).
CASES = {
    "indoor": (synthetic.indoor_pair, 0, (0.3, 1.0)),
    "indoor-low": (synthetic.indoor_pair, 1, (0.1, 0.3)),
    "lidar": (synthetic.lidar_pair, 0, (0.0, 1.0)),
    "object": (synthetic.object_pair, 0, (0.3, 1.0)),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    fn, seed, overlap = CASES[request.param]
    return request.param, overlap, fn(seed, overlap)


@pytest.fixture(scope="module")
def indoor():
    fn, seed, overlap = CASES["indoor"]
    return fn(seed, overlap)


def test_arrays_and_meta(case):
    name, overlap, (source, target, T, meta) = case
    kind = name.split("-")[0]
    assert source.dtype == np.float32 and source.ndim == 2 and source.shape[1] == 3
    assert target.dtype == np.float32 and target.ndim == 2 and target.shape[1] == 3
    assert np.isfinite(source).all() and np.isfinite(target).all()
    assert T.dtype == np.float64 and T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0) and np.array_equal(T[3], [0, 0, 0, 1])
    assert meta["kind"] == kind and meta["seed"] == CASES[name][1]
    assert meta["source_points"] == len(source) and meta["target_points"] == len(target)
    assert meta["overlap_at"] == synthetic.OVERLAP_RADIUS[kind]
    assert meta["overlap_range"] == list(overlap)
    json.dumps(meta)  # ready for meta.json as it is


def test_claimed_overlap_is_measured_and_in_range(case):
    name, (lo, hi), (source, target, T, meta) = case
    radius = meta["overlap_at"]
    independent = float(np.mean(aligned_distances(source, target, T) <= radius))
    assert meta["overlap"] == meta["overlap_after_gt"]
    assert lo <= meta["overlap"] <= hi
    assert independent == pytest.approx(meta["overlap"], abs=0.005)
    assert lo - 0.005 <= independent <= hi + 0.005


def test_not_aligned_at_identity(case):
    name, _, (source, target, T, meta) = case
    radius = meta["overlap_at"]
    at_identity = float(np.mean(aligned_distances(source, target, np.eye(4)) <= radius))
    assert at_identity == pytest.approx(meta["overlap_at_identity"], abs=0.005)
    if name == "lidar":
        # KITTI-like: gravity-aligned scans 2-10 m apart overlap partly even unaligned.
        assert meta["overlap"] > at_identity + 0.1
        assert 2.0 - 0.1 <= np.linalg.norm(T[:3, 3]) <= np.hypot(10.0, 1.0) + 0.1
    else:
        assert at_identity < 0.05  # one cloud is under a random rotation


# Median nearest-target distance of the overlapping source points after the ground truth, and
# median point-to-plane residual: both at the level of sensor noise and sampling, far below what
# a pose error of one voxel gives.
GT_LIMITS = {"indoor": (0.015, 0.006), "lidar": (0.2, 0.02), "object": (0.02, 0.004)}


def test_ground_truth_is_exact(case):
    name, _, (source, target, T, meta) = case
    kind = name.split("-")[0]
    radius = meta["overlap_at"]
    d = aligned_distances(source, target, T)
    median_limit, plane_limit = GT_LIMITS[kind]
    assert np.median(d[d <= radius]) < median_limit
    assert point_to_plane(source, target, T, radius) < plane_limit
    # A pose one overlap radius off breaks it: the test can tell a wrong ground truth.
    shifted = T.copy()
    shifted[:3, 3] += radius * np.array([0.6, 0.6, 0.5])
    assert point_to_plane(source, target, shifted, radius) > plane_limit


def test_density_is_realistic(case):
    name, _, (source, target, T, meta) = case
    kind = name.split("-")[0]
    for cloud in (source, target):
        spacing = float(np.median(cKDTree(cloud).query(cloud, k=2)[0][:, 1]))
        if kind == "object":
            assert len(cloud) == synthetic.OBJECT_POINTS
            assert 0.005 < spacing < 0.05
        else:
            voxel = synthetic.VOXEL_SIZE[kind]
            # Voxel barycentres of surfaces: neighbours 0.5-1 voxel apart, never closer than
            # the grid allows on average, never sparser than one voxel.
            assert 0.5 * voxel < spacing < 1.1 * voxel
            assert len(cloud) > (5_000 if kind == "indoor" else 3_000)


def test_lidar_sensor_geometry():
    source, target, _, _ = synthetic.lidar_pair(0)
    for cloud in (source, target):
        ranges = np.linalg.norm(cloud, axis=1)
        assert ranges.max() <= synthetic.LIDAR.max_range + 1.0
        # Sensor frame, 1.73 m above a flat road: nearby, the lowest points are the road (the
        # sensor tilts by ~0.5 deg, 7 cm at 8 m).
        near = np.hypot(cloud[:, 0], cloud[:, 1]) < 8.0
        assert np.percentile(cloud[near, 2], 10) == pytest.approx(-synthetic.LIDAR_HEIGHT, abs=0.15)
        elevation = np.degrees(np.arcsin(cloud[:, 2] / ranges))
        assert elevation.max() < synthetic.LIDAR.max_elevation_deg + 2.0


def test_indoor_fragments_are_within_depth_range(indoor):
    _, target, _, _ = indoor
    # The target is in its first camera's frame (z forward): depth of a fused sweep.
    assert np.percentile(target[:, 2], 1) > 0.2
    assert np.linalg.norm(target, axis=1).max() < synthetic.INDOOR_CAMERA.max_depth * 1.5


def test_determinism(indoor):
    again = synthetic.indoor_pair(*CASES["indoor"][1:])
    for a, b in zip(indoor[:3], again[:3]):
        np.testing.assert_array_equal(a, b)
    assert again[3] == indoor[3]
    other = synthetic.indoor_pair(2)
    assert len(other[0]) != len(indoor[0]) or not np.array_equal(other[0], indoor[0])
    for fn in (synthetic.lidar_pair, synthetic.object_pair):
        first, second, third = fn(3), fn(3), fn(4)
        for a, b in zip(first[:3], second[:3]):
            np.testing.assert_array_equal(a, b)
        assert first[3] == second[3]
        assert first[0].shape != third[0].shape or not np.array_equal(first[0], third[0])


def test_bad_arguments():
    with pytest.raises(ValueError, match="overlap"):
        synthetic.indoor_pair(0, (0.5, 0.2))
    with pytest.raises(ValueError, match="overlap"):
        synthetic.object_pair(0, (-0.1, 0.5))
    with pytest.raises(TypeError, match="overlap"):
        synthetic.object_pair(0, 0.5)
    with pytest.raises(ValueError, match="seed"):
        synthetic.lidar_pair(-1)
    with pytest.raises(TypeError, match="seed"):
        synthetic.lidar_pair(1.5)
    with pytest.raises(ValueError, match="kind"):
        synthetic.generate("forest", 1, None, 0, "unused")
    with pytest.raises(ValueError, match="pairs"):
        synthetic.generate("object", 0, None, 0, "unused")


def test_unreachable_overlap_is_an_error():
    # Two partial views never overlap completely once the subsampling differs.
    with pytest.raises(ValueError, match="widen"):
        synthetic.object_pair(0, (0.9999, 1.0))


def test_pair_seeds_are_independent():
    seeds = {synthetic.pair_seed(s, i) for s in range(3) for i in range(50)}
    assert len(seeds) == 150


# -------------------------------------------------------------------------------- gcnet synth


def test_synth_cli_writes_a_pair_folder(tmp_path, capsys):
    out = tmp_path / "pairs"
    argv = ["synth", "--kind", "object", "--pairs", "3", "--overlap", "0.4", "0.9", "--seed", "7",
            "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    assert "wrote 3 object pairs" in capsys.readouterr().out
    ds = PairFolder(out)
    assert len(ds) == 3
    for i, (source, target, T, meta) in enumerate(ds):
        assert meta["dataset_seed"] == 7 and meta["index"] == i
        assert meta["seed"] == synthetic.pair_seed(7, i)
        assert 0.4 <= meta["overlap"] <= 0.9
        assert measure_overlap(source, target, T, meta["overlap_at"]) == pytest.approx(meta["overlap"], abs=1e-6)
        independent = float(np.mean(aligned_distances(source, target, T) <= meta["overlap_at"]))
        assert independent == pytest.approx(meta["overlap"], abs=0.005)
    # Any pair regenerates alone from the seed in its meta.json.
    source, target, T, meta = synthetic.object_pair(ds[1].metadata["seed"], (0.4, 0.9))
    np.testing.assert_array_equal(source, ds[1].source)
    np.testing.assert_array_equal(T, ds[1].T_target_source)


def test_synth_cli_indoor(tmp_path):
    out = tmp_path / "indoor"
    argv = ["synth", "--kind", "indoor", "--pairs", "1", "--overlap", "0.1", "0.3", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    (pair,) = list(PairFolder(out))
    assert pair.metadata["kind"] == "indoor" and 0.1 <= pair.metadata["overlap"] <= 0.3
    assert pair.metadata["benchmark"] == "synthetic 3DLoMatch-like"


def test_synth_cli_bad_overlap_is_an_error(tmp_path, capsys):
    argv = ["synth", "--kind", "object", "--pairs", "1", "--overlap", "0.9", "0.1", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    assert "overlap" in capsys.readouterr().err


def test_synth_cli_kinds_match():
    assert tuple(synth_cli.KINDS) == synthetic.KINDS


def run_in_fresh_python(code: str, timeout: float) -> None:
    """Run ``code`` in a new interpreter (nothing imported yet); its stderr names a failure."""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, result.stderr


def test_imports_stay_light():
    run_in_fresh_python(
        "import sys, gcnet, gcnet.data, gcnet.data.synthetic, gcnet.cli.synth\n"
        "assert 'open3d' not in sys.modules, 'open3d imported'\n"
        "import gcnet.cli; gcnet.cli.build_parser()\n"
        "assert 'open3d' not in sys.modules, 'open3d imported by the parser'\n",
        timeout=120,
    )


def test_generators_run_without_open3d():
    # Open3D made unimportable: the scenes are numpy meshes cast by the native caster.
    run_in_fresh_python(
        "import sys\n"
        "sys.modules['open3d'] = None\n"
        "from gcnet.data import synthetic\n"
        "for fn in (synthetic.object_pair, synthetic.lidar_pair, synthetic.indoor_pair):\n"
        "    source, target, T, meta = fn(3)\n"
        "    assert len(source) > 1000 and len(target) > 1000, meta\n",
        timeout=300,
    )


def test_camera_frames_keep_the_scene_and_change_only_the_source_frame():
    from gcnet.data.synthetic import indoor_pair

    a = indoor_pair(5)
    b = indoor_pair(5, camera_frames=True)
    assert b[3]["camera_frames"] and not a[3]["camera_frames"]
    np.testing.assert_array_equal(a[1], b[1])  # the same target scan
    # Both ground truths bring their source onto the same target-frame points.
    def to_target(src, T):
        return src @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(to_target(a[0].astype(np.float64), a[2]), to_target(b[0].astype(np.float64), b[2]),
                               atol=1e-4)
    # In camera frames the relative pose is the camera motion: far from a random rotation.
    angle = np.degrees(np.arccos(np.clip((np.trace(b[2][:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 90


def test_indoor_fragments_keep_their_sensor_at_the_origin():
    """Both frames of a default indoor pair have the camera at the origin (scans come in their
    sensor's frame): the ground truth maps the source's origin to the source camera, which lies
    camera_baseline from the target camera at the target's origin; the source frame is still
    turned (no pair starts near identity)."""
    from gcnet.data.synthetic import indoor_pair

    for seed in (5, 11):
        _, _, T, meta = indoor_pair(seed)
        assert np.linalg.norm(T[:3, 3]) == pytest.approx(meta["camera_baseline"], abs=1e-6)
        _, _, T_cam, _ = indoor_pair(seed, camera_frames=True)
        # The two variants differ by a turn about the source camera only: same translation.
        np.testing.assert_allclose(T[:3, 3], T_cam[:3, 3], atol=1e-9)
        assert not np.allclose(T[:3, :3], T_cam[:3, :3], atol=1e-3)
