"""The benchmark datasets on fake data in the published layouts: ThreeDMatch, KITTIOdometry, MVPRG."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
from fake_datasets import (apply, kitti_calibration, rigid, write_fragments, write_kitti_sequence, write_mvp,
                           write_pair_list, write_threedmatch)

from conftest import REAL_BENCHMARK
from gcnet import io
from gcnet.data.kitti import KITTIOdometry, cache_key
from gcnet.data.threedmatch import ThreeDMatch
from gcnet.errors import FileFormatError, UnsafeFileError

# ----------------------------------------------------------------------------------- 3DMatch


@pytest.fixture
def threedmatch(tmp_path, rng):
    truth = write_threedmatch(tmp_path, rng)
    return tmp_path, truth


def test_threedmatch_pairs_map_source_onto_target(threedmatch):
    root, truth = threedmatch
    ds = ThreeDMatch(root, "test", "3DMatch")
    assert len(ds) == 2 * 6 and len(list(ds)) == len(ds)
    for source, target, T, meta in ds:
        assert source.dtype == np.float64 and source.shape == (60, 3)
        np.testing.assert_allclose(apply(T, source), target, atol=1e-9)
        poses, infos = truth[meta["scene"]]
        i, j = meta["i"], meta["j"]
        np.testing.assert_array_equal(meta["info"], infos[(i, j)])
        assert meta["n"] == 4 and i < j and meta["kind"] == "indoor-rgbd"
        T_i_j = np.linalg.inv(poses[i]) @ poses[j]
        expected = np.linalg.inv(T_i_j) if meta["gt_log_inverse"] else T_i_j
        np.testing.assert_allclose(T, expected, atol=1e-12)
        assert meta["gt_log_inverse"] == ((i, j) == (2, 3))


def test_threedmatch_names_indexing_and_orientation(threedmatch):
    root, _ = threedmatch
    ds = ThreeDMatch(root, "test")
    assert ds.names[0] == "scene-a/1-0"
    assert "scene-a/2-3" in ds.names  # the reversed entry: src = fragment 2, tgt = fragment 3
    pair = ds["scene-a/2-3"]
    assert (pair.metadata["i"], pair.metadata["j"], pair.metadata["gt_log_inverse"]) == (2, 3, True)
    np.testing.assert_array_equal(ds[-1].target, ds[len(ds) - 1].target)
    assert ds[0].metadata["overlap"] == pytest.approx(0.31)
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(KeyError):
        ds["scene-a/9-9"]


def test_threedmatch_paths_relative_to_the_split_folder_and_gt_root(tmp_path, rng):
    world = rng.uniform(-1, 1, (30, 3))
    poses = [rigid(rng) for _ in range(3)]
    write_fragments(tmp_path / "data" / "test" / "s", poses, world)
    T = np.linalg.inv(poses[0]) @ poses[2]
    write_pair_list(tmp_path / "data" / "configs" / "indoor" / "3DLoMatch.pkl", [("s", 2, 0, T, 0.2)])  # no "test/"
    gt = tmp_path / "gt" / "3DLoMatch" / "s"
    gt.mkdir(parents=True)
    io.write_gt_log(gt / "gt.log", [(0, 2, 3, T)])  # no gt.info: the pair has i, j but no info
    ds = ThreeDMatch(tmp_path / "data", "test", "3DLoMatch", gt_root=tmp_path / "gt")
    source, target, T_ds, meta = ds[0]
    np.testing.assert_allclose(apply(T_ds, source), target, atol=1e-9)
    assert (meta["i"], meta["j"], meta["benchmark"]) == (0, 2, "3DLoMatch") and "info" not in meta


def test_threedmatch_train_split_has_no_benchmark_ground_truth(tmp_path, rng):
    world = rng.uniform(-1, 1, (30, 3))
    poses = [rigid(rng) for _ in range(2)]
    write_fragments(tmp_path / "train" / "7-scenes-chess", poses, world)
    T = np.linalg.inv(poses[1]) @ poses[0]
    write_pair_list(tmp_path / "metadata" / "train_info.pkl", [("7-scenes-chess", 0, 1, T, 0.6)], prefix="train/")
    ds = ThreeDMatch(tmp_path, "train")
    source, target, T_ds, meta = ds[0]
    np.testing.assert_allclose(apply(T_ds, source), target, atol=1e-9)
    assert "info" not in meta and "i" not in meta and meta["split"] == "train"
    with pytest.raises(FileNotFoundError, match="val_info.pkl"):
        ThreeDMatch(tmp_path, "val")


def test_threedmatch_refuses_a_pickle_that_would_run_code(tmp_path):
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    (tmp_path / "test").mkdir()
    with open(tmp_path / "3DMatch.pkl", "wb") as f:
        pickle.dump({"src": [Evil()], "tgt": [], "rot": [], "trans": []}, f)
    with pytest.raises(UnsafeFileError, match="3DMatch.pkl"):
        ThreeDMatch(tmp_path, "test")
    assert not marker.exists()


def test_threedmatch_reports_missing_fragments_and_bad_lists(threedmatch):
    root, _ = threedmatch
    (root / "test" / "scene-b" / "cloud_bin_3.pth").unlink()
    with pytest.raises(FileNotFoundError, match="cloud_bin_3"):
        ThreeDMatch(root, "test")
    with open(root / "3DMatch.pkl", "wb") as f:
        pickle.dump({"src": ["a"], "tgt": ["b"], "rot": [np.eye(3) * 2], "trans": [np.zeros((3, 1))]}, f)
    with pytest.raises(FileFormatError, match="entry 0.*not a rigid"):
        ThreeDMatch(root, "test")
    with pytest.raises(ValueError, match="benchmark"):
        ThreeDMatch(root, "test", "3DMatchX")


@pytest.mark.parametrize("which", ["3DMatch", "3DLoMatch"])
def test_threedmatch_reads_the_benchmark_ground_truth(tmp_path, benchmark_gt, which):
    """Every pair of the benchmark's gt.log / gt.info is found, with its info matrix: the official
    files where ../shared/data is (expected values through gcnet.io's readers, the pair counts of
    data/README.md), and everywhere synthetic files in their layout (expected values as written)."""
    gt_root, truth = benchmark_gt
    if truth is None:
        scenes = {}
        for scene_dir in sorted((gt_root / which).iterdir()):
            infos = {(e.i, e.j): e.info for e in io.read_gt_info(scene_dir / "gt.info")}
            log = io.read_gt_log(scene_dir / "gt.log")
            scenes[scene_dir.name] = (log[0].n, [(e.i, e.j, e.T, infos[(e.i, e.j)]) for e in log])
        count = REAL_BENCHMARK[which]["pairs"]
    else:
        scenes = {name: (t.n, [(i, j, T, t.info[(i, j)]) for i, j, T in t.log]) for name, t in truth[which].items()}
        count = sum(len(t.log) for t in truth[which].values())
    entries, expected = [], {}
    for scene, (n, pairs) in scenes.items():
        folder = tmp_path / "test" / scene
        folder.mkdir(parents=True, exist_ok=True)
        for k in range(n):
            with open(folder / f"cloud_bin_{k}.pth", "wb") as f:
                pickle.dump(np.full((3, 3), float(k)), f)
        for i, j, T, info in pairs:
            entries.append((scene, j, i, T, 0.5))
            expected[f"{scene}/{j}-{i}"] = (i, j, n, T, info)
    write_pair_list(tmp_path / f"{which}.pkl", entries, prefix="test/")
    ds = ThreeDMatch(tmp_path, "test", which, gt_root=gt_root)
    assert len(ds) == count == len(expected)
    # the synthetic files hold the values written to 9 significant digits (%15.8e)
    info_tol, T_tol = (dict(rtol=0, atol=0), dict(rtol=0, atol=1e-12)) if truth is None else \
        (dict(rtol=1e-8, atol=0), dict(rtol=1e-8, atol=1e-12))
    for k in range(0, len(ds), 7 if truth is None else 1):
        source, target, T, meta = ds[k]
        i, j, n, T_expected, info = expected[meta["name"]]
        assert (meta["i"], meta["j"], meta["n"], meta["gt_log_inverse"]) == (i, j, n, False)
        np.testing.assert_allclose(meta["info"], info, **info_tol)
        np.testing.assert_allclose(T, T_expected, **T_tol)
        assert source[0, 0] == j and target[0, 0] == i


# ------------------------------------------------------------------------------------- KITTI


@pytest.fixture
def kitti(tmp_path, rng):
    world = rng.uniform([-20, -5, -30], [20, 5, 80], (80, 3))
    Tr = kitti_calibration()
    poses = {
        8: write_kitti_sequence(tmp_path, 8, 1.5 * np.arange(30), world, Tr, rng),
        9: write_kitti_sequence(tmp_path, 9, np.r_[np.zeros(10), 2.2 * np.arange(1, 16)], world, Tr, rng),
        10: write_kitti_sequence(tmp_path, 10, 0.4 * np.arange(12), world, Tr, rng),  # never 10 m
    }
    return tmp_path, poses, Tr


def test_kitti_published_pairs(kitti):
    root, _, _ = kitti
    ds = KITTIOdometry(root, "test")
    # 08 at 1.5 m a frame: frame t+7 is the first beyond 10 m, so t pairs with t+6; then t+7.
    # 09 stands still for frames 0-9, then 2.2 m a frame: frame 14 is the first beyond 10 m
    # from frame 0; then every 5th frame is. 10 never gets 10 m from anywhere.
    assert ds.names == ["08/000000-000006", "08/000007-000013", "08/000014-000020", "08/000021-000027",
                        "09/000000-000013", "09/000014-000018", "09/000019-000023"]
    assert all(ds[k].metadata["distance"] <= 10.0 for k in range(len(ds)))


def test_kitti_at_least_pairing(kitti):
    root, _, _ = kitti
    ds = KITTIOdometry(root, "test", pairing="at-least", sequences=[8])
    assert ds.names == ["08/000000-000007", "08/000008-000015", "08/000016-000023"]
    assert all(ds[k].metadata["distance"] >= 10.0 for k in range(len(ds)))


def test_kitti_ground_truth_maps_source_scan_onto_target_scan(kitti):
    root, poses, Tr = kitti
    ds = KITTIOdometry(root, "test")
    for source, target, T, meta in ds:
        assert source.dtype == np.float32 and source.shape == (80, 3)
        np.testing.assert_allclose(apply(T, source.astype(np.float64)), target, atol=2e-3)
        assert meta["gt_source"] == "poses" and meta["kind"] == "outdoor-lidar"
        P = poses[meta["sequence"]]
        expected = np.linalg.inv(Tr) @ np.linalg.inv(P[meta["target_frame"]]) @ P[meta["source_frame"]] @ Tr
        np.testing.assert_allclose(T, expected, atol=1e-9)


def test_kitti_uses_the_icp_cache_when_present(kitti, rng):
    root, _, _ = kitti
    refined = rigid(rng, 2.0)
    np.savez(root / "kitti_icp_gt.npz", **{cache_key(8, 7, 13): refined})
    ds = KITTIOdometry(root, "test")
    np.testing.assert_array_equal(ds["08/000007-000013"].T_target_source, refined)
    assert ds["08/000007-000013"].metadata["gt_source"] == "icp-cache"
    assert ds["08/000000-000006"].metadata["gt_source"] == "poses"
    assert KITTIOdometry(root, "test", icp_cache=None)["08/000007-000013"].metadata["gt_source"] == "poses"
    np.savez(root / "bad.npz", **{cache_key(8, 7, 13): 2 * np.eye(4)})
    with pytest.raises(FileFormatError, match="not rigid"):
        KITTIOdometry(root, "test", icp_cache=root / "bad.npz")


def test_kitti_missing_sequence_is_an_error(kitti):
    root, _, _ = kitti
    with pytest.raises(FileNotFoundError, match="sequence 00"):
        KITTIOdometry(root, "train")
    (root / "sequences" / "08" / "calib.txt").unlink()
    with pytest.raises(FileNotFoundError, match="calib.txt"):
        KITTIOdometry(root, "test")


# --------------------------------------------------------------------------------------- MVP


def test_mvp_test_split_transforms_map_source_onto_target(tmp_path, rng):
    pytest.importorskip("h5py")
    from gcnet.data.mvp import MVPRG

    data = write_mvp(tmp_path / "MVP_Test_RG.h5", rng, "test")
    ds = MVPRG(tmp_path / "MVP_Test_RG.h5", "test")
    assert len(ds) == 3 and ds.names[1] == "test/00001"
    for k, (source, target, T, meta) in enumerate(ds):
        assert source.dtype == np.float32 and source.shape == (64, 3) and T.dtype == np.float64
        np.testing.assert_allclose(apply(T, source.astype(np.float64)), target, atol=1e-5)
        assert meta["category"] == data["cat_labels"][k] and meta["rot_level"] == data["rot_level"][k]
        assert meta["kind"] == "object"


def test_mvp_train_split_is_identity_aligned(tmp_path, rng):
    pytest.importorskip("h5py")
    from gcnet.data.mvp import MVPRG

    data = write_mvp(tmp_path / "MVP_Train_RG.h5", rng, "train")
    source, target, T, meta = MVPRG(tmp_path / "MVP_Train_RG.h5", "train")[2]
    np.testing.assert_array_equal(T, np.eye(4))
    np.testing.assert_array_equal(source, data["src"][2])
    np.testing.assert_array_equal(target, data["tgt"][2])
    assert meta["match_level"] == data["match_level"][2]
    with pytest.raises(FileFormatError, match="rotated_src.*other split"):
        MVPRG(tmp_path / "MVP_Train_RG.h5", "test")


# ------------------------------------------------- 3DMatch: published rotations, their precision


def _published_list(tmp_path, rng, scale: float):
    """A pair list whose entry 1 holds its rotation scaled by ``scale`` (entry 0 is exact)."""
    world = rng.uniform(-1, 1, (30, 3))
    poses = [rigid(rng) for _ in range(3)]
    write_fragments(tmp_path / "test" / "s", poses, world)
    T0, T1 = np.linalg.inv(poses[1]) @ poses[0], np.linalg.inv(poses[2]) @ poses[1]
    printed = T1.copy()
    printed[:3, :3] *= scale
    write_pair_list(tmp_path / "3DMatch.pkl", [("s", 0, 1, T0, 0.5), ("s", 1, 2, printed, 0.5)], prefix="test/")
    return T0, T1


def test_threedmatch_accepts_published_rotations_at_their_printed_precision(tmp_path, rng, caplog):
    # Issue 17: 3DMatch.pkl holds rotations with |det R - 1| up to 1.7e-3 and |R^T R - I| up to
    # 1.2e-3; `gcnet eval --data 3dmatch:ROOT` stopped at the first ("entry 88: ... tolerance 0.001").
    T0, T1 = _published_list(tmp_path, rng, 1 + 6e-4)  # det 1 + 1.8e-3, |R^T R - I| = 1.2e-3
    with caplog.at_level("WARNING"):
        ds = ThreeDMatch(tmp_path, "test")
    assert ds.projected_pairs == (1,)
    assert "3DMatch.pkl: 1 of 2 rotations" in caplog.text and "nearest rotation" in caplog.text
    np.testing.assert_array_equal(ds[0].T_target_source, T0)  # within 1e-3: kept bit for bit
    T = ds[1].T_target_source
    # the nearest rotation to s R is R itself; the translation is kept as published
    np.testing.assert_allclose(T[:3, :3], T1[:3, :3], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(T[:3, 3], T1[:3, 3])
    np.testing.assert_allclose(apply(T, ds[1].source), ds[1].target, atol=1e-9)


def test_threedmatch_refuses_what_is_not_a_rotation_at_any_printed_precision(tmp_path, rng):
    _published_list(tmp_path, rng, 1 + 5e-3)  # det 1 + 1.5e-2
    with pytest.raises(FileFormatError, match=r"3DMatch.pkl: entry 1: rot/trans is not a rigid transform: .*tolerance 0.01"):
        ThreeDMatch(tmp_path, "test")
