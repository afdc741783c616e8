"""``gcnet multiway`` (issue 29): the .log it writes is read back by gcnet's own gt.log reader
and holds the sequence's exact poses (the oracle), the merged scene and the picture are
written, a rerun resumes from the edge journal (registering only what is missing), another
run's journal is refused, and bad outputs are refused before any work."""

from __future__ import annotations

import fcntl
import os

import numpy as np
import pytest

import gcnet.batch
from gcnet.cli import main
from gcnet.cli.multiway import edges_file, run_multiway_command
from gcnet.data.sequences import indoor_sequence
from gcnet.errors import GCNetError
from gcnet.io import read_gt_log, read_points
from gcnet.transforms import transformation_errors

pytest.importorskip("gtsam")


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scans")
    sequence = indoor_sequence(4, scans=4)
    paths = []
    for k, cloud in enumerate(sequence.clouds):
        np.save(folder / f"scan{k}.npy", cloud)
        paths.append(str(folder / f"scan{k}.npy"))
    return paths, sequence


@pytest.fixture(scope="module")
def first_run(scans, tmp_path_factory):
    paths, _ = scans
    out = tmp_path_factory.mktemp("run") / "trajectory.log"
    merged, plot = out.with_name("scene.ply"), out.with_name("graph.png")
    code = main(["multiway", *paths, "--out", str(out), "--merged", str(merged), "--plot", str(plot), "--quiet"])
    return code, out, merged, plot


def test_the_log_holds_the_exact_poses_and_gcnets_reader_reads_it(scans, first_run):
    paths, sequence = scans
    code, out, _, _ = first_run
    assert code == 0
    entries = read_gt_log(out)
    assert [(e.i, e.j, e.n) for e in entries] == [(0, k, 4) for k in range(4)]
    assert np.array_equal(entries[0].T, np.eye(4))
    for e in entries:
        rre, rte = transformation_errors(e.T, sequence.poses[e.j])
        assert rre < 2.0 and rte < 0.05


def test_merged_scene_and_picture_are_written(scans, first_run):
    _, sequence = scans
    _, _, merged, plot = first_run
    points = read_points(merged)
    everything = sum(len(c) for c in sequence.clouds)
    assert 0.2 * everything < len(points) < everything  # voxelised: overlaps merged
    # the merged scene lies where the exact poses put the scans
    from scipy.spatial import cKDTree

    from gcnet.transforms import apply

    truth = np.concatenate([apply(T, c) for T, c in zip(sequence.poses, sequence.clouds)])
    d, _ = cKDTree(truth).query(points)
    assert np.median(d) < 0.03
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_rerun_registers_only_the_missing_edges(scans, first_run, tmp_path, monkeypatch):
    paths, _ = scans
    _, out, _, _ = first_run
    lines = edges_file(out).read_bytes().splitlines(keepends=True)
    assert len(lines) == 6  # every pair of 4 scans
    resumed = tmp_path / "trajectory.log"
    # three whole records and a torn fourth, as a kill mid-write leaves them
    edges_file(resumed).write_bytes(b"".join(lines[:3]) + lines[3][: len(lines[3]) // 2])
    calls = []
    original = gcnet.batch.register_pair

    def counting(index, source, target, method, options):
        calls.append((source, target))
        return original(index, source, target, method, options)

    monkeypatch.setattr(gcnet.batch, "register_pair", counting)
    result = run_multiway_command(paths, resumed, progress=False)  # as the CLI: only options given
    assert len(calls) == 3
    assert len(edges_file(resumed).read_bytes().splitlines()) == 6
    assert np.allclose(result.poses, np.stack([e.T for e in read_gt_log(out)]), atol=1e-9)
    # a third run has nothing left to register
    calls.clear()
    again = run_multiway_command(paths, resumed, progress=False)  # as the CLI: only options given
    assert calls == []
    # the symmetric rivals each registration's verification judged are journalled and come back
    # (a resumed run's candidates need them: gcnet.multiway.candidates)
    import json

    recorded = {(r["i"], r["j"]): r["rivals"] for r in map(json.loads, lines[:3])}
    assert any(recorded.values())
    for e in again.edges:
        if (e.i, e.j) in recorded and not e.graph:
            assert np.allclose(np.array(e.rivals).reshape(-1, 4, 4), np.array(recorded[(e.i, e.j)]).reshape(-1, 4, 4))


def test_another_runs_journal_is_refused(scans, first_run, tmp_path):
    paths, _ = scans
    _, out, _, _ = first_run
    other = tmp_path / "trajectory.log"
    edges_file(other).write_bytes(edges_file(out).read_bytes())
    with pytest.raises(ValueError, match="another run"):
        run_multiway_command(paths, other, register_options={"seed": 7}, progress=False)
    with pytest.raises(ValueError, match="scan list changed"):
        run_multiway_command(paths[::-1], other, progress=False)


def test_a_second_run_on_one_output_is_refused(scans, tmp_path):
    paths, _ = scans
    out = tmp_path / "trajectory.log"
    fd = os.open(out.with_name("trajectory.lock"), os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(GCNetError, match="another gcnet multiway"):
            run_multiway_command(paths, out, progress=False)
    finally:
        os.close(fd)


def test_bad_outputs_are_refused_before_any_work(scans, tmp_path, capsys):
    paths, _ = scans
    assert main(["multiway", *paths, "--out", paths[0]]) == 2
    assert "never replaces an input" in capsys.readouterr().err
    assert main(["multiway", *paths, "--out", str(tmp_path / "poses.json")]) == 2
    assert ".log" in capsys.readouterr().err
    assert main(["multiway", *paths, "--out", str(tmp_path / "t.log"), "--plot", str(tmp_path / "g.bmp")]) == 2
    assert not edges_file(tmp_path / "t.log").exists()
    assert main(["multiway", paths[0], "--out", str(tmp_path / "t.log")]) == 2
    assert "at least 2" in capsys.readouterr().err


def test_no_refine_turns_every_icp_off_and_the_poses_stay_right(scans, first_run, tmp_path, monkeypatch, capsys):
    import json

    import gcnet.multiway.refine as refine

    paths, sequence = scans
    _, refined_out, _, _ = first_run
    calls = []
    original = refine._from_graph

    def counting(*args, **kwargs):
        calls.append(args[1:3])
        return original(*args, **kwargs)

    monkeypatch.setattr(refine, "_from_graph", counting)
    out = tmp_path / "trajectory.log"
    assert main(["multiway", *paths, "--out", str(out), "--no-refine", "--quiet"]) == 0
    assert calls == []  # no graph-seeded refinement
    records = [json.loads(line) for line in edges_file(out).read_text().splitlines()]
    assert len(records) == 6 and all(r["settings"]["refine"] is False for r in records)  # no pairwise ICP
    refined = [json.loads(line) for line in edges_file(refined_out).read_text().splitlines()]
    assert all(r["settings"]["refine"] is True for r in refined)
    by_pair = {(r["i"], r["j"]): np.array(r["transformation"]) for r in refined}
    assert any(not np.allclose(np.array(r["transformation"]), by_pair[(r["i"], r["j"])], atol=1e-6) for r in records)
    for e in read_gt_log(out):  # the poses without any ICP are still right, only less polished
        rre, rte = transformation_errors(e.T, sequence.poses[e.j])
        assert rre < 3.0 and rte < 0.08
    # and the default run did refine from the graph
    calls.clear()
    run_multiway_command(paths, tmp_path / "again.log", progress=False)
    assert calls
    assert main(["multiway", *paths, "--out", str(tmp_path / "x.log"), "--refine", "--no-refine"]) == 2
    assert "--no-refine" in capsys.readouterr().err


def test_unordered_scans_take_no_evidence_from_the_path_and_resume_the_same_journal(scans, first_run, tmp_path,
                                                                                       monkeypatch):
    """--unordered: the steps between consecutive scans are never measured (a spy on the path's
    jumps, which the ordered default calls), the journal of an ordered run resumes as it is (no
    edge registered again: ``ordered`` is no pairwise setting), and the poses stay right."""
    import shutil

    import gcnet.multiway.register as register
    import gcnet.multiway.solve as solve

    paths, sequence = scans
    _, ordered_out, _, _ = first_run
    out = tmp_path / "trajectory.log"
    shutil.copy(edges_file(ordered_out), edges_file(out))
    calls, registered = [], []
    original, original_edges = solve.path_jumps, register.register_edges
    monkeypatch.setattr(solve, "path_jumps", lambda *a, **k: calls.append(1) or original(*a, **k))
    monkeypatch.setattr(register, "register_edges",
                        lambda inputs, arrays, pairs, **k: registered.extend(pairs) or original_edges(inputs, arrays,
                                                                                                   pairs, **k))
    assert main(["multiway", *paths, "--out", str(out), "--unordered", "--quiet"]) == 0
    assert calls == [] and registered == []
    for e in read_gt_log(out):
        rre, rte = transformation_errors(e.T, sequence.poses[e.j])
        assert rre < 2.0 and rte < 0.05
    run_multiway_command(paths, out, progress=False)  # the ordered default measures the path
    assert calls
