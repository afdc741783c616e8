"""Where the FPFH methods' normals face (gcnet.methods.fpfh.orientation_viewpoint).

FPFH depends on the normals' signs, so a surface seen in two scans must get the same sign in
both. The oracle is the ground truth: at the points of a synthetic pair that lie on the same
surface (within 1.5 voxels under the exact pose), the source normal turned by the pose must
point the same way as the target's.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import gcnet
from gcnet import geometry
from gcnet.methods.fpfh import SENSOR_ORIGIN_REACH, orientation_viewpoint

import synthetic_sources


def test_auto_takes_the_origin_of_a_sensor_frame():
    rng = np.random.default_rng(0)
    in_front = rng.uniform((-1, -1, 0.5), (1, 1, 3), size=(500, 3))  # a depth camera's view
    around = rng.uniform(-30, 30, size=(500, 3))  # a LiDAR in the middle of its scan
    for cloud in (in_front, around):
        point, rule = orientation_viewpoint(cloud)
        assert rule == "origin" and np.array_equal(point, np.zeros(3))


def test_auto_takes_the_centroid_when_the_origin_is_no_viewpoint():
    rng = np.random.default_rng(1)
    cloud = rng.uniform(0, 2, size=(400, 3))
    diagonal = np.linalg.norm(np.ptp(cloud, axis=0))
    far = cloud + [SENSOR_ORIGIN_REACH * diagonal * 1.5 + 2, 0, 0]  # map coordinates, say
    point, rule = orientation_viewpoint(far)
    assert rule == "centroid"
    np.testing.assert_allclose(point, far.mean(axis=0))
    # Just inside the reach the origin is still taken.
    near = cloud + [SENSOR_ORIGIN_REACH * diagonal * 0.9 - 0.0, 0, 0] - [cloud[:, 0].min(), 0, 0]
    assert orientation_viewpoint(near)[1] == "origin"


def test_explicit_rules_and_points():
    cloud = np.random.default_rng(2).normal(size=(50, 3)) + 100
    assert orientation_viewpoint(cloud, "origin")[1] == "origin"
    np.testing.assert_allclose(orientation_viewpoint(cloud, "centroid")[0], cloud.mean(axis=0))
    point, rule = orientation_viewpoint(cloud, (1, 2, 3))
    assert rule == "given" and point.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("bad, error", [("sensor", ValueError), ((1, 2), ValueError), ((0, np.nan, 0), ValueError),
                                        ("", ValueError), (object(), TypeError)])
def test_bad_viewpoints_are_refused(bad, error):
    with pytest.raises(error, match="viewpoint"):
        orientation_viewpoint(np.zeros((5, 3)) + np.arange(5)[:, None], bad)


def test_register_refuses_a_bad_viewpoint_by_name():
    source, target, _, _ = synthetic_sources.indoor_pair_moved()
    with pytest.raises(ValueError, match="viewpoint"):
        gcnet.register(source, target, viewpoint="sensor")


def _agreeing_signs(source, target, T, view_source, view_target, voxel=0.05) -> float:
    """The share of source points on a surface the target also saw (within 1.5 voxels under T)
    whose normal, turned by T, points the target normal's way."""
    src = geometry.grid_subsample(source, voxel).points.astype(np.float64)
    tgt = geometry.grid_subsample(target, voxel).points.astype(np.float64)
    ns = geometry.estimate_normals(src, k=30, radius=2 * voxel, orient_towards=view_source)
    nt = geometry.estimate_normals(tgt, k=30, radius=2 * voxel, orient_towards=view_target)
    moved = src @ T[:3, :3].T + T[:3, 3]
    distance, nearest = cKDTree(tgt).query(moved)
    on_both = distance < 1.5 * voxel
    # Only well-defined normals: nearly parallel ones (|cos| > 0.9), so a crease is no vote.
    cos = np.einsum("ij,ij->i", ns[on_both] @ T[:3, :3].T, nt[nearest[on_both]])
    clear = np.abs(cos) > 0.9
    return float(np.mean(cos[clear] > 0))


def test_sensor_viewpoints_orient_a_shared_surface_alike_in_both_scans():
    # A low-overlap pair: the centroids of the two fragments lie far apart, so facing them flips
    # walls between the scans; facing each sensor (the frames' origins) does not.
    from gcnet.data.synthetic import indoor_pair

    source, target, T, _ = indoor_pair(3, (0.15, 0.3))
    by_sensor = _agreeing_signs(source, target, T, orientation_viewpoint(source)[0], orientation_viewpoint(target)[0])
    by_centroid = _agreeing_signs(source, target, T, source.mean(axis=0), target.mean(axis=0))
    assert by_sensor > 0.97, by_sensor
    assert by_sensor > by_centroid, (by_sensor, by_centroid)


def test_a_given_viewpoint_follows_a_moved_frame():
    # The user knows where the sensor is in a cloud that is not in its sensor's frame: that point,
    # moved with the cloud, orients the normals as the sensor frame did.
    from gcnet.data.synthetic import indoor_pair

    source, target, T, _ = indoor_pair(3, (0.15, 0.3))
    M = np.eye(4)
    M[:3, 3] = (40.0, -25.0, 7.0)  # far enough that "auto" would not take the origin
    moved = source @ M[:3, :3].T + M[:3, 3]
    assert orientation_viewpoint(moved)[1] == "centroid"
    agree = _agreeing_signs(moved, target, T @ np.linalg.inv(M), M[:3, 3], np.zeros(3))
    assert agree > 0.97, agree


def _write_pcd(path, points, viewpoint=None):
    """A binary PCD written here (not with gcnet's writer), with a VIEWPOINT line when given."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    lines = ["VERSION 0.7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", f"WIDTH {len(pts)}",
             "HEIGHT 1"]
    if viewpoint is not None:
        lines.append("VIEWPOINT " + " ".join(str(float(v)) for v in viewpoint) + " 1 0 0 0")
    lines += [f"POINTS {len(pts)}", "DATA binary"]
    path.write_bytes(("\n".join(lines) + "\n").encode() + pts.tobytes())


def test_a_pcd_viewpoint_is_read_and_passed_on(tmp_path, monkeypatch):
    from gcnet import io
    from gcnet.methods import fpfh as fpfh_method

    source, target, T, _ = synthetic_sources.indoor_pair_moved()
    shift = np.array([40.0, -25.0, 7.0])  # the source far from its sensor: "auto" alone would not know
    _write_pcd(tmp_path / "s.pcd", np.asarray(source) + shift, viewpoint=shift)
    _write_pcd(tmp_path / "t.pcd", target)  # no VIEWPOINT line
    _write_pcd(tmp_path / "t0.pcd", target, viewpoint=(0, 0, 0))  # PCL's default
    np.testing.assert_allclose(io.read_viewpoint(tmp_path / "s.pcd"), shift, rtol=1e-6)
    assert io.read_viewpoint(tmp_path / "t.pcd") is None and io.read_viewpoint(tmp_path / "t0.pcd") is None
    seen = []
    real = fpfh_method.orientation_viewpoint
    monkeypatch.setattr(fpfh_method, "orientation_viewpoint",
                        lambda points, viewpoint="auto": seen.append(viewpoint) or real(points, viewpoint))
    result = gcnet.register(tmp_path / "s.pcd", tmp_path / "t.pcd")
    assert result.info["viewpoint"] == ["given", "origin"]
    np.testing.assert_allclose(np.asarray(seen[0], float), shift, rtol=1e-6)
    # The file's viewpoint is the sensor's: with it the pair registers (against the known pose).
    M = np.eye(4)
    M[:3, 3] = shift
    errors = gcnet.transforms.transformation_errors(result.transformation, T @ np.linalg.inv(M))
    assert errors[0] < 5 and errors[1] < 0.1, errors
    # viewpoint= given by the user wins over the file's.
    assert gcnet.register(tmp_path / "s.pcd", tmp_path / "t.pcd", viewpoint="centroid").info["viewpoint"] == \
        ["centroid", "centroid"]


def test_a_malformed_pcd_viewpoint_names_the_file(tmp_path):
    from gcnet import io
    from gcnet.errors import FileFormatError

    path = tmp_path / "bad.pcd"
    path.write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
                     b"VIEWPOINT 0 0 nan 1 0 0 0\nPOINTS 1\nDATA ascii\n0 0 0\n")
    with pytest.raises(FileFormatError, match="bad.pcd.*VIEWPOINT"):
        io.read_viewpoint(path)


def test_the_command_line_takes_viewpoint_and_auto_voxel(tmp_path):
    from gcnet.cli import build_parser
    from gcnet.cli.options import register_options

    parser = build_parser()
    args = parser.parse_args(["register", "a.ply", "b.ply", "--viewpoint", "1,2,3", "--voxel-size", "auto"])
    assert register_options(args) == {"voxel_size": "auto", "viewpoint": (1.0, 2.0, 3.0)}  # only what was given
    for bad in (["--viewpoint", "sensor"], ["--viewpoint", "1,2"], ["--voxel-size", "-1"], ["--voxel-size", "x"]):
        with pytest.raises(SystemExit):
            parser.parse_args(["register", "a.ply", "b.ply", *bad])


def test_duplicated_points_leave_the_automatic_voxel_alone():
    # Every point written twice (a merge of a cloud with itself, a reader that repeats rows) is
    # the same surface: the voxel must not chase a point count the cloud cannot reach.
    from gcnet.methods.fpfh import auto_voxel_size

    source, target, _, _ = synthetic_sources.indoor_pair_moved()
    sparse = np.asarray(target)[::8]  # fewer points than the voxel's target count
    once = auto_voxel_size(sparse, sparse)
    twice = auto_voxel_size(np.repeat(sparse, 2, axis=0), np.repeat(sparse, 2, axis=0))
    assert twice == pytest.approx(once, rel=0.25), (once, twice)
    dense = auto_voxel_size(source, target)
    assert auto_voxel_size(np.repeat(source, 3, axis=0), target) == pytest.approx(dense, rel=0.1)
    # Two distinct points repeated: a voxel at their scale, never a vanishing one.
    two = np.repeat(np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]), 10_000, axis=0)
    assert auto_voxel_size(two, two) > 1e-3
