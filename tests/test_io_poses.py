"""gcnet.io poses and benchmark ground truth: round trips, the 3DMatch / 3DLoMatch files (the real
ones where ../shared/data is, synthetic ones in their layout everywhere), KITTI layouts, and
errors naming the file, line and tolerance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import REAL_BENCHMARK
from gcnet import io
from gcnet.errors import FileFormatError
from registration_oracles import scipy_rigid

SUITES = ("3DMatch", "3DLoMatch")


def rigid(seed, scale=3.0):
    return scipy_rigid(seed, scale)


def _numbers(a) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(a))


def info_matrix(seed):
    A = np.random.default_rng(seed).normal(size=(6, 6))
    return A @ A.T  # symmetric positive semi-definite, like a sum of J^T J


# ------------------------------------------------------------------------------ single poses


@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-3, 1.0, 1e5]))
def test_pose_round_trip_is_exact(tmp_path_factory, seed, scale):
    T = rigid(seed, scale)
    path = tmp_path_factory.mktemp("pose") / "T.txt"
    io.write_pose(path, T)
    back = io.read_pose(path)
    assert back.dtype == np.float64 and np.array_equal(back, T)


def test_pose_with_three_rows_gets_the_last_row(tmp_path):
    T = rigid(1)
    (tmp_path / "T.txt").write_text("\n".join(_numbers(row) for row in T[:3]) + "\n")
    np.testing.assert_array_equal(io.read_pose(tmp_path / "T.txt"), T)


def test_non_rigid_pose_file_names_the_tolerance(tmp_path):
    T = rigid(2)
    T[:3, :3] *= 1.01
    np.savetxt(tmp_path / "T.txt", T)
    with pytest.raises(FileFormatError, match=r"T\.txt.*not a rigid transform.*tolerance"):
        io.read_pose(tmp_path / "T.txt")
    assert io.read_pose(tmp_path / "T.txt", atol=0.05).shape == (4, 4)  # a looser tolerance admits it


@pytest.mark.parametrize("shear, rigid_enough", [(5e-4, True), (2e-3, False)])
def test_rigidity_tolerance_is_1e3_on_r_transpose_r(tmp_path, shear, rigid_enough):
    # R (I + shear E01) keeps det R = 1 and puts exactly `shear` off the diagonal of R^T R.
    T = rigid(4)
    T[:3, :3] = T[:3, :3] @ (np.eye(3) + shear * np.eye(3, k=1) * [[1], [0], [0]])
    np.savetxt(tmp_path / "T.txt", T, fmt="%.17g")
    if rigid_enough:
        np.testing.assert_array_equal(io.read_pose(tmp_path / "T.txt"), T)
    else:
        with pytest.raises(FileFormatError, match=r"R\^T R - I.*tolerance 0.001"):
            io.read_pose(tmp_path / "T.txt")


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 0 0 0\n0 1 0 0\n", "found 2 non-blank lines"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n", "line 4: expected 4 numbers"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n", "line 3: not numbers"),
        ("1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n", "det R"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "last row"),
    ],
    ids=["rows", "short-row", "text", "reflection", "last-row"],
)
def test_malformed_pose_files(tmp_path, text, message):
    (tmp_path / "T.txt").write_text(text)
    with pytest.raises(FileFormatError, match=message) as info:
        io.read_pose(tmp_path / "T.txt")
    assert str(tmp_path / "T.txt") in str(info.value)


def test_write_pose_refuses_non_rigid_matrices(tmp_path):
    with pytest.raises(ValueError, match=r"\bT\b.*rigid"):
        io.write_pose(tmp_path / "T.txt", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match=r"shape \(4, 4\)"):
        io.write_pose(tmp_path / "T.txt", np.eye(3))


# --------------------------------------------------------------------- 3DMatch, synthetic


def test_gt_log_and_gt_info_round_trip(tmp_path):
    log = [(0, 2, 60, rigid(0)), (5, 17, 60, rigid(1)), (58, 59, 60, np.eye(4))]
    info = [(i, j, n, info_matrix(k)) for k, (i, j, n, _) in enumerate(log)]
    io.write_gt_log(tmp_path / "gt.log", log)
    io.write_gt_info(tmp_path / "gt.info", info)
    for written, back in [(log, io.read_gt_log(tmp_path / "gt.log")), (info, io.read_gt_info(tmp_path / "gt.info"))]:
        assert len(back) == len(written)
        for (i, j, n, matrix), entry in zip(written, back):
            assert (entry.i, entry.j, entry.n) == (i, j, n)
            assert np.array_equal(entry[3], matrix)
    assert io.read_gt_log(tmp_path / "gt.log")[1].T is not None  # named fields


def test_gt_log_errors_name_the_pair_and_line(tmp_path):
    T = rigid(3)
    T[0, 0] += 0.1
    text = "0\t1\t60\n" + "\n".join(_numbers(row) for row in np.eye(4)) + "\n"
    text += "0\t2\t60\n" + "\n".join(_numbers(row) for row in T) + "\n"
    (tmp_path / "gt.log").write_text(text)
    with pytest.raises(FileFormatError, match=r"pair \(0, 2\) after line 6 is not rigid"):
        io.read_gt_log(tmp_path / "gt.log")
    (tmp_path / "gt.log").write_text(text.rsplit("\n", 2)[0])
    with pytest.raises(FileFormatError, match="truncated"):
        io.read_gt_log(tmp_path / "gt.log")
    with pytest.raises(ValueError, match=r"entries\[0\] matrix is not a rigid"):
        io.write_gt_log(tmp_path / "out.log", [(0, 2, 60, T)])
    with pytest.raises(ValueError, match=r"entries\[0\] must be \(i, j, n, matrix\)"):
        io.write_gt_log(tmp_path / "out.log", [(0, 2, T)])


def test_gt_info_must_be_symmetric(tmp_path):
    S = info_matrix(0)
    S[0, 5] += 1.0
    with pytest.raises(ValueError, match="not symmetric"):
        io.write_gt_info(tmp_path / "gt.info", [(0, 1, 3, S)])


def test_gt_overlap_lines(tmp_path):
    (tmp_path / "gt_overlap.log").write_text("0,1,0.8017\n0,2,0.4621\n")
    entries = io.read_gt_overlap(tmp_path / "gt_overlap.log")
    assert entries == [io.OverlapEntry(0, 1, 0.8017), io.OverlapEntry(0, 2, 0.4621)]
    (tmp_path / "bad.log").write_text("0,1,0.8\n0,2,1.5\n")
    with pytest.raises(FileFormatError, match="line 2: overlap 1.5"):
        io.read_gt_overlap(tmp_path / "bad.log")


# -------------------------------------------------------------- 3DMatch, the benchmark's files
# `benchmark_gt` (conftest) is the official files of ../shared/data when present, and always a
# synthetic copy of their layout written by tests/synthetic_sources.py, whose values are known.


def scene_folders(root, suite):
    return sorted(p for p in (root / suite).iterdir() if p.is_dir())


@pytest.mark.parametrize("suite", SUITES)
def test_benchmark_gt_files(benchmark_gt, suite):
    """Every scene's gt.log, gt.info and gt_overlap.log read: consistent pair lists, rigid
    poses, information matrices of the benchmark's form; on the synthetic files, every value
    read is the value written."""
    root, truth = benchmark_gt
    folders = scene_folders(root, suite)
    if truth is None:
        expected_scenes, expected_pairs = REAL_BENCHMARK[suite]["scenes"], REAL_BENCHMARK[suite]["pairs"]
    else:
        expected_scenes, expected_pairs = len(truth[suite]), sum(len(t.log) for t in truth[suite].values())
    assert len(folders) == expected_scenes
    pairs = 0
    for folder in folders:
        log = io.read_gt_log(folder / "gt.log")  # checks every matrix is rigid within 1e-3
        info = io.read_gt_info(folder / "gt.info")
        overlap = {(e.i, e.j): e.overlap for e in io.read_gt_overlap(folder / "gt_overlap.log")}
        pairs += len(log)
        assert [(e.i, e.j, e.n) for e in info] == [(e.i, e.j, e.n) for e in log]
        n = log[0].n
        # gt_overlap.log lists every fragment pair i < j of the scene.
        assert sorted(overlap) == [(i, j) for i in range(n) for j in range(i + 1, n)]
        assert all(0 <= e.i < e.j < e.n == n for e in log)
        T = np.stack([e.T for e in log])
        assert np.abs(T[:, :3, :3].transpose(0, 2, 1) @ T[:, :3, :3] - np.eye(3)).max() < 1e-3
        assert np.abs(np.linalg.det(T[:, :3, :3]) - 1).max() < 1e-3
        S = np.stack([e.info for e in info])
        assert (np.linalg.eigvalsh(S).min(axis=1) > -1e-9 * np.abs(S).max(axis=(1, 2))).all()
        assert np.allclose(S[:, :3, :3], S[:, :1, :1] * np.eye(3))  # N I: N points per pair
        if suite == "3DLoMatch":  # 3DLoMatch is, by definition, the pairs of 10-30 % overlap
            assert all(0.1 <= overlap[(e.i, e.j)] <= 0.3 for e in log)
        if truth is not None:  # the values written, printed with 9 significant digits
            written = truth[suite][folder.name]
            assert [(e.i, e.j, e.n) for e in log] == [(i, j, written.n) for i, j, _ in written.log]
            np.testing.assert_allclose(T, np.stack([T_w for _, _, T_w in written.log]), rtol=1e-8, atol=0)
            np.testing.assert_allclose(S, np.stack([written.info[(e.i, e.j)] for e in info]), rtol=1e-8, atol=0)
            assert overlap == pytest.approx(written.overlap, abs=1e-12)
    assert pairs == expected_pairs


def test_benchmark_gt_log_round_trips(benchmark_gt, tmp_path):
    root, _ = benchmark_gt
    folder = scene_folders(root, "3DMatch")[0]
    log = io.read_gt_log(folder / "gt.log")
    io.write_gt_log(tmp_path / "gt.log", log)
    back = io.read_gt_log(tmp_path / "gt.log")
    assert all(a.i == b.i and a.j == b.j and np.array_equal(a.T, b.T) for a, b in zip(log, back))
    assert np.array_equal(back[0].T, np.loadtxt(folder / "gt.log", skiprows=1, max_rows=4))


# ----------------------------------------------------------------------------------- KITTI


def test_kitti_poses(tmp_path):
    poses = np.stack([rigid(k, 50.0) for k in range(5)])
    np.savetxt(tmp_path / "00.txt", poses[:, :3].reshape(5, 12), fmt="%.17g")
    back = io.read_kitti_poses(tmp_path / "00.txt")
    assert back.shape == (5, 4, 4) and np.array_equal(back, poses)


def test_kitti_poses_errors(tmp_path):
    (tmp_path / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FileFormatError, match="line 2: expected 12 numbers"):
        io.read_kitti_poses(tmp_path / "00.txt")
    (tmp_path / "01.txt").write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(FileFormatError, match="line 1: not a rigid"):
        io.read_kitti_poses(tmp_path / "01.txt")


@pytest.mark.parametrize("layout", ["odometry", "object", "raw"])
def test_kitti_calibration_layouts(tmp_path, layout):
    T = rigid(7, 1.0)
    projection = _numbers(np.arange(12.0))
    if layout == "odometry":  # sequences/XX/calib.txt
        text = "".join(f"P{k}: {projection}\n" for k in range(4)) + f"Tr: {_numbers(T[:3])}\n"
    elif layout == "object":
        text = f"P2: {projection}\nR0_rect: {_numbers(np.eye(3))}\nTr_velo_to_cam: {_numbers(T[:3])}\n"
    else:  # raw calib_velo_to_cam.txt
        text = f"calib_time: 15-Mar-2012 11:37:16\nR: {_numbers(T[:3, :3])}\nT: {_numbers(T[:3, 3])}\ndelta_f: 0 0\n"
    (tmp_path / "calib.txt").write_text(text)
    np.testing.assert_array_equal(io.read_kitti_calibration(tmp_path / "calib.txt"), T)


def test_kitti_calibration_without_the_transform(tmp_path):
    (tmp_path / "calib.txt").write_text("P0: " + _numbers(np.arange(12.0)) + "\n")
    with pytest.raises(FileFormatError, match="no velodyne-to-camera transform"):
        io.read_kitti_calibration(tmp_path / "calib.txt")


# ------------------------------------------------------------ published precision, cut files


@pytest.mark.parametrize("digits", [6, 8])  # KITTI's poses print %e (6 decimals), 3DMatch's gt.log %.8e
def test_poses_printed_at_the_published_precision_load(tmp_path, digits):
    poses = np.stack([rigid(k, 200.0) for k in range(40)])
    text = "".join(" ".join(f"{v:.{digits}e}" for v in T[:3].ravel()) + "\n" for T in poses)
    (tmp_path / "00.txt").write_text(text)
    back = io.read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_allclose(back, poses, rtol=10.0 ** -digits, atol=10.0 ** -digits)
    log = "".join(f"{k}\t{k + 1}\t41\n" + "".join(" ".join(f"{v:.{digits}e}" for v in row) + "\n" for row in T)
                  for k, T in enumerate(poses))
    (tmp_path / "gt.log").write_text(log)
    assert [e.i for e in io.read_gt_log(tmp_path / "gt.log")] == list(range(40))


def test_text_files_cut_inside_their_last_value_are_errors(tmp_path):
    # "... 4.621000e+01" cut to "... 4.62" would still read as a number
    pose = rigid(5, 50.0)
    (tmp_path / "00.txt").write_text(_numbers(pose[:3]) + "\n")
    (tmp_path / "cut.txt").write_text(_numbers(pose[:3])[:-3])
    np.testing.assert_array_equal(io.read_kitti_poses(tmp_path / "00.txt")[0], pose)
    with pytest.raises(FileFormatError, match=r"cut.txt: line 1: the file ends inside a value"):
        io.read_kitti_poses(tmp_path / "cut.txt")
    overlap = "0,1,0.8017\n0,2,0.4621\n"
    (tmp_path / "gt_overlap.log").write_text(overlap[:-3])
    with pytest.raises(FileFormatError, match="line 2: the file ends inside a value"):
        io.read_gt_overlap(tmp_path / "gt_overlap.log")
    # a single pose: the 4-row form may end without a line break (its last row is 0 0 0 1), the
    # 3-row form (last number a translation) may not
    (tmp_path / "T4.txt").write_text("\n".join(_numbers(row) for row in pose))
    np.testing.assert_array_equal(io.read_pose(tmp_path / "T4.txt"), pose)
    (tmp_path / "T3.txt").write_text("\n".join(_numbers(row) for row in pose[:3]))
    with pytest.raises(FileFormatError, match="line 3: the file ends inside a value"):
        io.read_pose(tmp_path / "T3.txt")
