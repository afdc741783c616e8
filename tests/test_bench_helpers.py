"""The benchmarks' helper logic that needs no registration: KISS-Matcher's input scaling
(benchmarks/timing.py, with a closed-form estimator standing in for kiss_matcher, which is not
a test dependency) and bench_accuracy's resumable journal."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_accuracy
import timing


def _kabsch(src: np.ndarray, tgt: np.ndarray):
    """R, t minimising sum |R src_i + t - tgt_i|^2 (row i of each is a pair): the oracle estimator."""
    cs, ct = src.mean(0), tgt.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (tgt - ct))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, ct - R @ cs


def _pose(seed: int, max_t: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.uniform(-max_t, max_t, 3)
    return T


@pytest.mark.parametrize("voxel", [0.0012, 0.004, 0.0099])
def test_kiss_register_scales_small_voxels_up_and_the_translation_back(voxel):
    # a 0.15 m object (the bunny's size): KISS-Matcher would refuse the voxel, so the clouds go in scaled
    T = _pose(7, 0.1)
    src = np.random.default_rng(1).uniform(-0.075, 0.075, (200, 3))
    tgt = src @ T[:3, :3].T + T[:3, 3]
    seen = {}

    def estimate(s, t, v):
        seen.update(src=s, tgt=t, voxel=v)
        R, tr = _kabsch(s.astype(np.float64), t.astype(np.float64))
        return R, tr, True, {"extraction": 0.0}

    out = timing.kiss_register(src, tgt, voxel, estimate=estimate)
    scale = 0.01 / voxel
    assert out.scale == pytest.approx(scale)
    assert seen["voxel"] == pytest.approx(0.01) and seen["voxel"] >= timing.KISS_MIN_VOXEL * (1 - 1e-12)
    assert seen["src"].dtype == np.float32 and seen["tgt"].dtype == np.float32
    np.testing.assert_allclose(seen["src"], src * scale, rtol=1e-6, atol=1e-6)
    # the estimator saw a translation `scale` times the true one; the outcome is in the caller's metres
    np.testing.assert_allclose(out.transformation[:3, :3], T[:3, :3], atol=1e-5)
    np.testing.assert_allclose(out.transformation[:3, 3], T[:3, 3], atol=1e-6)
    assert out.valid is True and out.stages == {"extraction": 0.0}


def test_kiss_register_leaves_voxels_of_1cm_and_more_alone():
    T = _pose(3, 2.0)
    src = np.random.default_rng(2).uniform(-2, 2, (100, 3))
    tgt = src @ T[:3, :3].T + T[:3, 3]
    seen = {}

    def estimate(s, t, v):
        seen.update(src=s, voxel=v)
        R, tr = _kabsch(s.astype(np.float64), t.astype(np.float64))
        return R, tr, False, {}

    out = timing.kiss_register(src, tgt, 0.05, estimate=estimate)
    assert out.scale == 1.0 and seen["voxel"] == 0.05 and out.valid is False
    np.testing.assert_array_equal(seen["src"], src.astype(np.float32))
    np.testing.assert_allclose(out.transformation, T, atol=1e-4)


@pytest.mark.parametrize("voxel", [0.0, -0.01, float("nan")])
def test_kiss_scale_rejects_a_voxel_that_is_not_positive(voxel):
    with pytest.raises(ValueError, match="voxel"):
        timing.kiss_scale(voxel)


def _record(name, method, seed, band="indoor", success=True):
    return {"band": band, "name": name, "method": method, "seed": seed, "success": success}


def test_journal_round_trip_and_resume_skips_what_is_there(tmp_path):
    path = tmp_path / "records.jsonl"
    assert bench_accuracy.load_journal(path) == ({}, {})
    written = [_record("a", "fpfh-gc", 0), _record("a", "kiss-matcher", 0, success=False), _record("b", "fpfh-gc", 0)]
    for r in written:
        bench_accuracy.append_line(path, r)
    done, unfinished = bench_accuracy.load_journal(path)
    assert unfinished == {}
    assert done == {("indoor", r["name"], r["method"], 0): r for r in written}
    methods = ["fpfh-gc", "kiss-matcher", "open3d-fpfh"]
    assert bench_accuracy.missing(done, "indoor", "a", methods, [0]) == [("open3d-fpfh", 0)]
    assert bench_accuracy.missing(done, "indoor", "b", methods, [0, 1]) == [
        ("fpfh-gc", 1), ("kiss-matcher", 0), ("kiss-matcher", 1), ("open3d-fpfh", 0), ("open3d-fpfh", 1)]
    # another band with the same pair name is not done
    assert bench_accuracy.missing(done, "real", "a", ["fpfh-gc"], [0]) == [("fpfh-gc", 0)]


def test_journal_drops_a_line_cut_by_a_kill_and_appends_cleanly_after_it(tmp_path):
    path = tmp_path / "records.jsonl"
    bench_accuracy.append_line(path, _record("a", "fpfh-gc", 0))
    full = json.dumps(_record("a", "fpfh", 0)) + "\n"
    with open(path, "a", encoding="utf-8") as f:
        f.write(full[: len(full) // 2])  # killed in the middle of a line
    done, _ = bench_accuracy.load_journal(path)
    assert list(done) == [("indoor", "a", "fpfh-gc", 0)]
    bench_accuracy.append_line(path, _record("a", "fpfh", 0))
    lines = path.read_text(encoding="utf-8").splitlines()
    assert [json.loads(ln)["method"] for ln in lines] == ["fpfh-gc", "fpfh"]


def test_tally_counts_success_and_converged_precision():
    records = [
        {"success": True, "converged": True, "correct": True, "seconds": 0.1, "error": None},
        {"success": False, "converged": True, "correct": False, "seconds": 0.3, "error": None},
        {"success": False, "converged": False, "correct": True, "seconds": 0.2, "error": None},
        {"success": False, "converged": False, "correct": None, "seconds": None, "error": "RuntimeError: x"},
    ]
    t = bench_accuracy.tally(records)
    assert (t.runs, t.successes, t.converged, t.converged_correct, t.errors) == (4, 1, 2, 1, 1)
    assert t.rate == 0.25 and t.precision == 0.5 and t.median_ms == pytest.approx(200.0)


def test_journal_counts_runs_started_and_never_finished(tmp_path):
    # a run that crashed the process leaves its "started" line and no record: retried, then failed
    path = tmp_path / "records.jsonl"
    key_a, key_b = ("indoor", "a", "kiss-matcher", 0), ("indoor", "b", "fpfh-gc", 0)
    for _ in range(2):
        bench_accuracy.append_line(path, bench_accuracy.started_line(*key_a))
    bench_accuracy.append_line(path, bench_accuracy.started_line(*key_b))
    bench_accuracy.append_line(path, _record("b", "fpfh-gc", 0))
    done, unfinished = bench_accuracy.load_journal(path)
    assert list(done) == [key_b] and unfinished == {key_a: 2}
    failed = bench_accuracy.crash_record(*key_a, unfinished[key_a])
    assert bench_accuracy.record_key(failed) == key_a and failed["success"] is False and "2 times" in failed["error"]


def test_kiss_register_rejects_a_cloud_of_fewer_than_3_points():
    # kiss_matcher segfaults on an empty cloud: the helper refuses it first, naming the argument
    with pytest.raises(ValueError, match="target"):
        timing.kiss_register(np.zeros((10, 3)), np.zeros((0, 3)), 0.05, estimate=lambda *a: pytest.fail("called"))
