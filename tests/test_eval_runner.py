"""The evaluation runner and `gcnet eval` with fake methods on small fake datasets."""

from __future__ import annotations

import json
from pathlib import Path

import fake_methods
import numpy as np
import pytest
from fake_datasets import apply, rigid, write_threedmatch

from gcnet import cli, methods
from gcnet.data.pair_folder import PairFolder, write_pair
from gcnet.data.threedmatch import ThreeDMatch
from gcnet.evaluation.records import make_record, read_records
from gcnet.evaluation.runner import run_evaluation
from gcnet.result import RegistrationResult

for _name in ("kabsch", "identity", "bare", "flaky", "interrupting"):
    methods.register_method(f"fake-{_name}", getattr(fake_methods, f"make_{_name}"))

# name -> (points, rotation degrees, translation, kind); 150 / 160 points trip make_flaky.
PAIRS = {
    "a-big": (120, 90.0, [1.0, -0.5, 0.3], "indoor-rgbd"),
    "b-small": (130, 1.0, [0.05, 0.0, 0.0], "indoor-rgbd"),
    "c-outdoor": (140, 3.0, [1.0, 0.0, 0.0], "outdoor-lidar"),  # identity passes KITTI's rule only
    "d-raise": (150, 60.0, [0.5, 0.5, 0.5], "indoor-rgbd"),
    "e-giveup": (160, 45.0, [-1.0, 0.0, 0.2], "indoor-rgbd"),
}
# The outcome each fake method implies: name -> (status, success).
EXPECTED = {
    "fake-kabsch": {name: ("ok", True) for name in PAIRS},
    "fake-identity": {"a-big": ("ok", False), "b-small": ("ok", True), "c-outdoor": ("ok", True),
                      "d-raise": ("ok", False), "e-giveup": ("ok", False)},
    # A bare matrix reports no score and no correspondences: eval verifies it as gcnet.register
    # does, and a pose nothing can verify is not converged, however close it happens to be.
    "fake-bare": {name: ("failed", False) for name in PAIRS},
    "fake-flaky": {"a-big": ("ok", True), "b-small": ("ok", True), "c-outdoor": ("ok", True),
                   "d-raise": ("failed", False), "e-giveup": ("failed", False)},
}


def _rotation(rng, degrees: float, translation) -> np.ndarray:
    T = rigid(rng, degrees)
    T[:3, 3] = translation
    return T


@pytest.fixture
def pairs_dir(tmp_path, rng):
    """Pairs whose points sit on a 0.5 m grid (so a wrong correspondence is >= 0.5 m off)."""
    grid = np.stack(np.meshgrid(*[np.arange(6) * 0.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    for name, (n, degrees, translation, kind) in PAIRS.items():
        source = grid[rng.permutation(len(grid))[:n]]
        T = _rotation(rng, degrees, translation)
        write_pair(tmp_path / "pairs" / name, source, apply(T, source), T, {"kind": kind})
    return tmp_path / "pairs"


def _run(dataset, method, out, **kwargs):
    return run_evaluation(dataset, method, out, progress=False, **kwargs)


def _comparable(records):
    """Records without their clock readings (seconds, timings, info's total_seconds)."""
    def without_clock(record):
        kept = {k: v for k, v in record.items() if k not in ("seconds", "timings")}
        kept["info"] = {k: v for k, v in record["info"].items() if k != "total_seconds"}
        return kept

    return {r["name"]: without_clock(r) for r in records}


@pytest.mark.parametrize("method", sorted(EXPECTED))
def test_records_match_what_the_fake_methods_imply(pairs_dir, tmp_path, method):
    summary = _run(PairFolder(pairs_dir), method, tmp_path / "out", plots=False)
    records = {r["name"]: r for r in read_records(tmp_path / "out" / "pairs.jsonl")}
    assert set(records) == set(PAIRS)
    for name, (status, success) in EXPECTED[method].items():
        r = records[name]
        assert (r["status"], r["success"]) == (status, success), name
        assert r["rule"] == ("kitti" if PAIRS[name][3] == "outdoor-lidar" else "indoor")
        if method in ("fake-identity", "fake-bare"):
            assert r["inlier_ratio"] is None and r["rre"] == pytest.approx(PAIRS[name][1], abs=1e-6)
        elif status == "ok":
            n = PAIRS[name][0]
            assert r["inlier_ratio"] == pytest.approx((n // 2) / n)
            assert r["rre"] < 1e-3 and r["rte"] < 1e-5 and r["point_error"] < 1e-5
    if method == "fake-flaky":
        assert records["d-raise"]["error"] == "RuntimeError: boom" and records["d-raise"]["T_est"] is None
        assert records["e-giveup"]["error"] == "fake: gave up" and records["e-giveup"]["T_est"] is not None
    assert summary["pairs"] == 5 and summary["successful"] == sum(s for _, s in EXPECTED[method].values())


def test_resuming_skips_recorded_pairs(pairs_dir, tmp_path):
    out, dataset = tmp_path / "out", PairFolder(pairs_dir)
    fake_methods.CALLS.clear()
    first = _run(dataset, "fake-kabsch", out, limit=2, plots=False)
    assert first["pairs"] == 2 and fake_methods.CALLS == [120, 130]
    lines = (out / "pairs.jsonl").read_text().splitlines()
    _run(dataset, "fake-kabsch", out, plots=False)
    assert fake_methods.CALLS == [120, 130, 140, 150, 160]
    after = (out / "pairs.jsonl").read_text().splitlines()
    assert after[:2] == lines and len(after) == 5
    with open(out / "pairs.jsonl", "a") as f:  # a run killed mid-write leaves a torn line
        f.write(after[0][:40])
    again = _run(dataset, "fake-kabsch", out, plots=False)
    assert fake_methods.CALLS == [120, 130, 140, 150, 160] and again["pairs"] == 5
    assert (out / "pairs.jsonl").read_text().splitlines() == after
    with pytest.raises(ValueError, match="another run"):
        _run(dataset, "fake-identity", out)


def test_two_workers_give_the_same_records_as_one(pairs_dir, tmp_path):
    one = _run(PairFolder(pairs_dir), "fake-flaky", tmp_path / "one", plots=False)
    fake_methods.CALLS.clear()
    two = _run(PairFolder(pairs_dir), "fake-flaky", tmp_path / "two", workers=2, plots=False)
    assert fake_methods.CALLS == []  # every pair ran in a worker process
    assert two["threads"] >= 1 and one["threads"] is None
    assert _comparable(one["records"]) == _comparable(two["records"])
    assert [r["name"] for r in read_records(tmp_path / "two" / "pairs.jsonl")] == sorted(PAIRS)


def _independent_summary(records):
    """The summary numbers recomputed from the JSON lines with plain numpy."""
    rre, rte, success = [], [], []
    for r in records:
        T, G = np.array(r["T_est"] or np.full((4, 4), np.nan)), np.array(r["T_gt"])
        rre.append(np.degrees(np.arccos(np.clip((np.trace(G[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1))))
        rte.append(np.linalg.norm(T[:3, 3] - G[:3, 3]))
        max_rre, max_rte = (5.0, 2.0) if r["meta"]["kind"] == "outdoor-lidar" else (15.0, 0.3)
        success.append(r["status"] == "ok" and rre[-1] < max_rre and rte[-1] < max_rte)
    rre, rte, success = np.array(rre), np.array(rte), np.array(success)
    ratios = np.array([r["inlier_ratio"] for r in records if r["inlier_ratio"] is not None])
    no_ratios = len(ratios) == 0
    return {
        "success_rate": success.mean(),
        "rre_median": np.median(rre[success]), "rre_mean": rre[success].mean(),
        "rte_median": np.median(rte[success]), "rte_mean": rte[success].mean(),
        "inlier_ratio_mean": None if no_ratios else ratios.mean(),
        "feature_matching_recall": None if no_ratios else (ratios > 0.05).mean(),
        "time_mean_seconds": np.mean([r["seconds"] for r in records]),
    }


@pytest.mark.parametrize("method", ["fake-flaky", "fake-identity"])
def test_summary_and_plots_agree_with_the_records(pairs_dir, tmp_path, method):
    out = tmp_path / "out"
    _run(PairFolder(pairs_dir), method, out)
    for name in ("rre_cdf.png", "rte_cdf.png", "inlier_ratio_hist.png", "score_reliability.png", "before_after.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    summary = json.loads((out / "summary.json").read_text())
    records = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    expected = _independent_summary(records)
    for key, value in expected.items():
        if value is None:
            assert summary[key] is None, key
        else:
            assert summary[key] == pytest.approx(value, rel=1e-9, abs=1e-5), key  # arccos near 0: ~1e-6 deg
    statuses = [status for status, _ in EXPECTED[method].values()]
    assert (summary["pairs"], summary["ok"], summary["failed"]) == (5, statuses.count("ok"), statuses.count("failed"))


# How often `converged` was right, per fake method, from EXPECTED's ground truth: (judged pairs,
# precision of converged, recall of converged, share of wrong poses rejected).
FLAG_QUALITY = {
    "fake-identity": (5, 2 / 5, 1.0, 0.0),  # says converged everywhere; right on b and c only
    "fake-flaky": (4, 1.0, 1.0, 1.0),  # d raised (no estimate to judge); e's identity is wrong, not converged
}


@pytest.mark.parametrize("method", sorted(FLAG_QUALITY))
def test_the_summary_says_how_often_converged_was_right(pairs_dir, tmp_path, method):
    summary = _run(PairFolder(pairs_dir), method, tmp_path / "out", plots=False)
    judged, precision, recall, rejected = FLAG_QUALITY[method]
    assert summary["judged"] == judged
    assert summary["converged_precision"] == pytest.approx(precision)
    assert summary["converged_recall"] == pytest.approx(recall)
    assert summary["wrong_rejected"] == pytest.approx(rejected)
    records = {r["name"]: r for r in read_records(tmp_path / "out" / "pairs.jsonl")}
    assert records["e-giveup"]["correct"] is False
    assert records["b-small"]["correct"] is True


def test_the_progress_line_counts_each_outcome_apart():
    from collections import Counter

    from gcnet.evaluation.runner import outcome, progress_status

    base = {"success": False, "T_est": [[1.0]], "converged": True, "evaluated": True}
    records = [dict(base, success=True), dict(base), dict(base), dict(base, converged=False),
               dict(base, T_est=None, converged=None), dict(base, evaluated=False)]
    counts = Counter(outcome(r) for r in records)
    assert progress_status(counts) == "1 successful, 2 wrong, 1 rejected, 1 errored, 1 not judged"


def test_resuming_accepts_the_data_folder_however_it_is_spelled(pairs_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(pairs_dir.parent)
    out = tmp_path / "out"
    fake_methods.CALLS.clear()
    _run(PairFolder(pairs_dir), "fake-kabsch", out, limit=2, plots=False, data_label="pairs")
    for spelling in ("pairs/", str(pairs_dir), "./pairs"):
        _run(PairFolder(pairs_dir), "fake-kabsch", out, limit=2, plots=False, data_label=spelling)
    assert fake_methods.CALLS == [120, 130]  # every spelling resumed the same run: nothing redone
    with pytest.raises(ValueError, match="another run"):
        _run(PairFolder(pairs_dir), "fake-kabsch", out, plots=False, data_label=str(tmp_path))


def test_ctrl_c_ends_eval_in_one_line_and_the_run_resumes(pairs_dir, tmp_path, capsys):
    out = tmp_path / "out"
    fake_methods.CALLS.clear()
    argv = ["eval", "--data", str(pairs_dir), "--method", "fake-interrupting", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted" in err[0] and "resume" in err[0]
    assert [r["name"] for r in read_records(out / "pairs.jsonl")] == ["a-big", "b-small"]
    fake_methods.INTERRUPT_AT = -1  # the user runs the same command again
    try:
        assert cli.main(argv) == 0
    finally:
        fake_methods.INTERRUPT_AT = 140
    assert fake_methods.CALLS == [120, 130, 140, 140, 150, 160]
    assert len(read_records(out / "pairs.jsonl")) == 5


@pytest.mark.slow
def test_eval_tables_piped_to_a_file_do_not_wrap(pairs_dir, tmp_path):
    """Long pair names stay on one line when stdout is not a terminal."""
    import subprocess
    import sys

    long_name = "a-pair-whose-name-is-much-longer-than-eighty-columns-of-a-terminal-would-allow-to-show"
    (pairs_dir / "a-big").rename(pairs_dir / long_name)
    code = ("import sys, fake_methods; from gcnet import cli, methods; "
            "methods.register_method('fake-kabsch', fake_methods.make_kabsch); "
            f"sys.exit(cli.main(['eval', '--data', {str(pairs_dir)!r}, '--method', 'fake-kabsch', "
            f"'--out', {str(tmp_path / 'out')!r}, '--quiet']))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          cwd=str(Path(__file__).parent))
    assert done.returncode == 0, done.stderr
    assert any(long_name in line for line in done.stdout.splitlines()), done.stdout


def test_the_calibration_error_is_the_binned_gap():
    from gcnet.evaluation.summary import calibration_error

    # Two bins: scores 0.05 (1 of 4 right: gap 0.2) and 0.95 (4 of 4 right: gap 0.05).
    scores = [0.05] * 4 + [0.95] * 4
    correct = [1, 0, 0, 0] + [1] * 4
    assert calibration_error(scores, correct) == pytest.approx(0.5 * 0.2 + 0.5 * 0.05)
    assert calibration_error([], []) is None


@pytest.mark.parametrize("kind, rule", [("lidar", "kitti"), ("outdoor-lidar", "kitti"), ("object", "object"),
                                        ("object-range-scan", "object"), ("indoor", "indoor"),
                                        ("indoor-rgbd", "indoor")])
def test_each_kind_is_judged_by_its_benchmark_rule(kind, rule):
    from gcnet.evaluation.records import RULE_TEXT, rule_for

    assert rule_for({"kind": kind}) == rule
    assert RULE_TEXT[rule]


def test_the_object_rule_scales_with_the_object():
    from gcnet.evaluation.records import object_radius, pose_within_rule

    unit = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    assert object_radius(unit) == pytest.approx(1.0)
    assert object_radius(unit * 0.1) == pytest.approx(0.1)
    assert pose_within_rule("object", 5.0, 0.05, radius=1.0)
    assert not pose_within_rule("object", 5.0, 0.05, radius=0.1)  # 5 cm is half a 10 cm object
    assert not pose_within_rule("object", 12.0, 0.0, radius=1.0)
    assert pose_within_rule("kitti", 4.9, 1.9) and not pose_within_rule("kitti", 4.9, 2.1)


def test_an_unreadable_pair_is_recorded_as_failed(pairs_dir, tmp_path):
    (pairs_dir / "b-small" / "source.npy").write_bytes(b"not a numpy file")
    summary = _run(PairFolder(pairs_dir), "fake-kabsch", tmp_path / "out", plots=False)
    records = {r["name"]: r for r in summary["records"]}
    assert records["b-small"]["status"] == "failed" and records["b-small"]["seconds"] is None
    assert records["b-small"]["error"].startswith("reading the pair failed: ValueError")
    assert all(records[n]["success"] for n in PAIRS if n != "b-small")


def test_3dmatch_pairs_are_judged_by_the_gt_info_rmse(tmp_path, rng):
    write_threedmatch(tmp_path / "3dm", rng, reversed_pairs=((0, 2),))
    dataset = ThreeDMatch(tmp_path / "3dm", "test")
    good = _run(dataset, "fake-kabsch", tmp_path / "good", plots=False)
    for r in good["records"]:
        assert r["rule"] == "3dmatch-rmse" and r["evaluated"] == (abs(r["meta"]["i"] - r["meta"]["j"]) > 1)
        assert r["success"] == r["evaluated"] and r["rmse"] < 1e-6
    assert good["evaluated"] == 6 and good["success_rate"] == 1.0 and good["scene_success_rate"] == 1.0
    bad = _run(dataset, "fake-identity", tmp_path / "bad", plots=False)
    assert bad["success_rate"] == 0.0 and all(r["rmse"] > 0.2 for r in bad["records"])


def test_rmse_of_a_reversed_pair_uses_the_gt_log_direction(rng):
    """For a pair listed as (i -> j), the gt.info error is that of the inverse estimate on
    fragment j's points: here checked against the displacement of those points."""
    points_j = rng.uniform(-1, 1, (500, 3))  # fragment j, the gt.log source
    J = np.concatenate([np.broadcast_to(np.eye(3), (500, 3, 3)),
                        -2 * np.cross(points_j[:, :, None], np.eye(3)[None], axis=1)], axis=2)
    info = np.einsum("nki,nkj->ij", J, J)  # sum of J^T J, J = [I, -2 [p]x]
    T_i_j = rigid(rng)
    T_gt = np.linalg.inv(T_i_j)  # this pair maps fragment i into fragment j
    T_est = T_gt @ rigid(rng, 0.5, 0.01)
    meta = {"name": "s/1-3", "info": info, "i": 1, "j": 3, "gt_log_inverse": True}
    record = make_record(0, RegistrationResult(T_est, converged=True), T_gt, meta, points_j, 0.0)
    dT = np.linalg.inv(T_i_j) @ np.linalg.inv(T_est)  # T_gt_ij^-1 T_est_ij
    expected = np.sqrt(np.mean(np.sum((apply(dT, points_j) - points_j) ** 2, axis=1)))
    assert record["rmse"] == pytest.approx(expected, rel=0.02)
    assert record["success"] == (expected <= 0.2)


def test_gcnet_eval_command(pairs_dir, tmp_path, capsys):
    out = tmp_path / "cli"
    code = cli.main(["eval", "--data", str(pairs_dir), "--method", "fake_methods:make_kabsch", "--out", str(out),
                     "--limit", "3", "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "success rate" in printed and "100.0 % of 3 evaluated" in printed and "a-big" in printed
    assert json.loads((out / "summary.json").read_text())["pairs"] == 3


def test_data_specs_open_each_dataset_and_mvp_gets_its_losses(pairs_dir, tmp_path, rng):
    pytest.importorskip("h5py")
    from fake_datasets import write_mvp

    from gcnet.data.kitti import KITTIOdometry
    from gcnet.data.mvp import MVPRG
    from gcnet.data import open_dataset

    write_threedmatch(tmp_path / "3dm", rng, benchmark="3DLoMatch")
    (tmp_path / "kitti" / "sequences").mkdir(parents=True)
    write_mvp(tmp_path / "mvp.h5", rng, "test")
    assert isinstance(open_dataset(str(pairs_dir)), PairFolder)
    assert isinstance(open_dataset(f"pairs:{pairs_dir}"), PairFolder)
    lo = open_dataset(f"3dlomatch:{tmp_path / '3dm'}")
    assert isinstance(lo, ThreeDMatch) and lo.benchmark == "3DLoMatch" and len(lo) == 12
    with pytest.raises(FileNotFoundError, match="sequence 08"):
        open_dataset(f"kitti:{tmp_path / 'kitti'}")
    assert KITTIOdometry(tmp_path / "kitti", "test", sequences=[]).names == []
    mvp = open_dataset(f"mvp:{tmp_path / 'mvp.h5'}")
    assert isinstance(mvp, MVPRG)
    summary = _run(mvp, "fake-identity", tmp_path / "out", plots=False)
    rre = [r["rre"] for r in summary["records"]]
    point_errors = [np.mean(np.linalg.norm(apply(np.eye(4), s) - apply(T, s), axis=1)) for s, _, T, _ in mvp]
    assert summary["mvp"]["L_R"] == pytest.approx(np.mean(rre))
    assert summary["mvp"]["L_RMSE"] == pytest.approx(np.mean(point_errors), rel=1e-6)


# ----------------------------------------------- run files: named records, lock, damaged run.json (issue 26)


def test_every_record_names_its_method_and_settings(pairs_dir, tmp_path):
    out = tmp_path / "out"
    _run(PairFolder(pairs_dir), "fake-kabsch", out, options={"voxel_size": 0.25}, limit=2, plots=False,
         data_label="pairs", inlier_ratio_distance=0.2)
    header = json.loads((out / "run.json").read_text())
    for record in read_records(out / "pairs.jsonl"):
        assert record["method"] == "fake-kabsch"
        assert record["settings"] == {"options": {"voxel_size": 0.25}, "data": "pairs", "inlier_ratio_distance": 0.2,
                                      "min_score": 0.5}
        assert {"method": record["method"], **record["settings"]} == header


def test_records_of_another_method_appended_are_refused_not_summarised(pairs_dir, tmp_path):
    dataset = PairFolder(pairs_dir)
    _run(dataset, "fake-kabsch", tmp_path / "a", limit=2, plots=False)
    _run(dataset, "fake-identity", tmp_path / "b", plots=False)
    summary = (tmp_path / "a" / "summary.json").read_text()
    with open(tmp_path / "a" / "pairs.jsonl", "a") as f:  # what a user's `cat b/pairs.jsonl >> a/pairs.jsonl` does
        f.write((tmp_path / "b" / "pairs.jsonl").read_text())
    with pytest.raises(ValueError, match=r"record 3 \(pair a-big\) is of another run .*fake-identity") as caught:
        _run(dataset, "fake-kabsch", tmp_path / "a", plots=False)
    assert "\n" not in str(caught.value)
    assert (tmp_path / "a" / "summary.json").read_text() == summary  # no summary of mixed records


def _hold_lock(out):
    """A separate process that holds out/run.lock as a running eval does, until killed."""
    import subprocess
    import sys

    code = ("import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, str(os.getpid()).encode()); print('held', flush=True); "
            "sys.stdin.read()")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out / "run.lock")], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_a_second_run_on_one_folder_stops_at_once_and_a_killed_run_leaves_no_stale_lock(pairs_dir, tmp_path,
                                                                                       capsys):
    out = tmp_path / "out"
    out.mkdir()
    holder = _hold_lock(out)
    fake_methods.CALLS.clear()
    try:
        argv = ["eval", "--data", str(pairs_dir), "--method", "fake-kabsch", "--out", str(out), "--quiet"]
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "in use by another gcnet eval" in err and f"process {holder.pid}" in err
        assert fake_methods.CALLS == [] and not (out / "pairs.jsonl").exists()
    finally:
        holder.kill()  # as a crash or kill -9 would end it
        holder.wait()
    assert _run(PairFolder(pairs_dir), "fake-kabsch", out, plots=False)["pairs"] == 5
    assert len(read_records(out / "pairs.jsonl")) == 5


@pytest.mark.parametrize("damage", ["", "{\"method\": ", "[1, 2]"])
def test_a_damaged_run_json_is_rebuilt_from_the_records_and_the_run_resumes(pairs_dir, tmp_path, damage, caplog):
    out, dataset = tmp_path / "out", PairFolder(pairs_dir)
    _run(dataset, "fake-kabsch", out, limit=2, plots=False)
    header = (out / "run.json").read_text()
    (out / "run.json").write_text(damage)
    fake_methods.CALLS.clear()
    with caplog.at_level("WARNING"):
        assert _run(dataset, "fake-kabsch", out, plots=False)["pairs"] == 5
    assert fake_methods.CALLS == [140, 150, 160]  # the two recorded pairs were not redone
    assert (out / "run.json").read_text() == header
    assert str(out / "run.json") in caplog.text and "rewritten from the records" in caplog.text


def test_a_damaged_run_json_with_records_of_another_run_is_refused_naming_it(pairs_dir, tmp_path):
    out, dataset = tmp_path / "out", PairFolder(pairs_dir)
    _run(dataset, "fake-identity", out, limit=2, plots=False)
    (out / "run.json").write_text("")
    with pytest.raises(ValueError, match="another run"):
        _run(dataset, "fake-kabsch", out, plots=False)
    legacy = tmp_path / "legacy"  # records of a gcnet that did not name their run
    _run(dataset, "fake-kabsch", legacy, limit=1, plots=False)
    line = json.loads((legacy / "pairs.jsonl").read_text())
    del line["method"], line["settings"]
    (legacy / "pairs.jsonl").write_text(json.dumps(line) + "\n")
    (legacy / "run.json").write_text("")
    with pytest.raises(ValueError, match=r"run\.json is damaged \(empty\)"):
        _run(dataset, "fake-kabsch", legacy, plots=False)


def test_an_empty_run_json_of_a_run_killed_at_start_does_not_block(pairs_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text("")
    assert _run(PairFolder(pairs_dir), "fake-kabsch", out, plots=False)["pairs"] == 5
    assert json.loads((out / "run.json").read_text())["method"] == "fake-kabsch"
