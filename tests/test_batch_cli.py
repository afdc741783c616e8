"""``gcnet batch`` (issue 28): the pair list, resume after a kill (a torn last line, a SIGKILLed
client), a worker killed mid-run, and the lock. Every pair's record exactly once, and its pose
the one gcnet.register gives that pair (the oracle), whatever was killed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import gcnet
from gcnet.cli import main
from gcnet.cli.batch import RESULTS_FILE, read_pair_list
from gcnet.data.synthetic import indoor_pair
from gcnet.io import read_pose

SEEDS = (1, 2, 3)
REPEATS = 3  # the list names each pair this often: 9 lines, enough work to kill something mid-run


@pytest.fixture(scope="module")
def pair_list(tmp_path_factory):
    """A pair list (relative paths, a comment, a blank line) and each line's expected pose."""
    root = tmp_path_factory.mktemp("batch")
    lines, expected = ["# three synthetic rooms, each listed three times", ""], []
    for seed in SEEDS:
        source, target, _, _ = indoor_pair(seed)
        np.save(root / f"s{seed}.npy", source)
        np.save(root / f"t{seed}.npy", target)
    poses = {seed: gcnet.register(root / f"s{seed}.npy", root / f"t{seed}.npy").transformation for seed in SEEDS}
    for _ in range(REPEATS):
        for seed in SEEDS:
            lines.append(f"s{seed}.npy t{seed}.npy  # seed {seed}")
            expected.append(poses[seed])
    (root / "pairs.txt").write_text("\n".join(lines) + "\n")
    return root / "pairs.txt", expected


def records_of(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / RESULTS_FILE).read_text().splitlines()]


def check_every_pair_once(out: Path, expected) -> None:
    records = records_of(out)
    assert sorted(r["index"] for r in records) == list(range(len(expected)))  # each exactly once
    for record in records:
        T = expected[record["index"]]
        assert record["converged"]
        assert np.array_equal(np.array(record["transformation"]), T)
        assert np.array_equal(read_pose(out / "poses" / f"{record['name']}.txt"), T)


def test_pair_list_skips_comments_and_joins_relative_paths(tmp_path):
    (tmp_path / "sub").mkdir()
    listing = tmp_path / "sub" / "pairs.txt"
    listing.write_text("# header\n\na.ply b.ply\n  /abs/c.npy 'd e.npy'  # note\n")
    assert read_pair_list(listing) == [(str(tmp_path / "sub" / "a.ply"), str(tmp_path / "sub" / "b.ply")),
                                       ("/abs/c.npy", str(tmp_path / "sub" / "d e.npy"))]
    listing.write_text("a.ply\n")
    with pytest.raises(ValueError, match=r"pairs.txt: line 1"):
        read_pair_list(listing)


@pytest.mark.slow
def test_resume_after_a_torn_last_line_does_each_pair_once(pair_list, tmp_path):
    listing, expected = pair_list
    out = tmp_path / "out"
    assert main(["batch", str(listing), "--out", str(out), "--quiet"]) == 0
    check_every_pair_once(out, expected)
    lines = (out / RESULTS_FILE).read_bytes().splitlines(keepends=True)
    # a kill after 4 records, in the middle of writing the 5th
    (out / RESULTS_FILE).write_bytes(b"".join(lines[:4]) + lines[4][: len(lines[4]) // 2])
    assert main(["batch", str(listing), "--out", str(out), "--quiet"]) == 0
    check_every_pair_once(out, expected)
    assert (out / RESULTS_FILE).read_bytes().splitlines(keepends=True)[:4] == lines[:4]  # kept, not redone


@pytest.mark.slow
def test_a_sigkilled_client_resumes_without_loss_or_duplicates(pair_list, tmp_path):
    listing, expected = pair_list
    out = tmp_path / "out"
    command = [sys.executable, "-m", "gcnet", "batch", str(listing), "--out", str(out), "--quiet"]
    client = subprocess.Popen(command, env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not ((out / RESULTS_FILE).exists() and
                                               (out / RESULTS_FILE).read_bytes().count(b"\n") >= 2):
        time.sleep(0.05)
    client.send_signal(signal.SIGKILL)
    client.wait()
    before = (out / RESULTS_FILE).read_bytes().count(b"\n")
    assert 2 <= before < len(expected), "the kill came too late to test a resume"
    assert main(["batch", str(listing), "--out", str(out), "--quiet"]) == 0
    check_every_pair_once(out, expected)


@pytest.mark.slow
def test_a_worker_killed_mid_run_still_gives_every_record_once(pair_list, cluster, tmp_path):
    import distributed

    listing, expected = pair_list
    out = tmp_path / "out"
    with distributed.Client(cluster.scheduler_address) as client:
        pids = client.run(os.getpid)
    killed = []

    def kill_one_worker_after_the_first_record():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not ((out / RESULTS_FILE).exists() and
                                                   (out / RESULTS_FILE).read_bytes().count(b"\n") >= 1):
            time.sleep(0.02)
        pid = sorted(pids.values())[0]
        os.kill(pid, signal.SIGKILL)
        killed.append((out / RESULTS_FILE).read_bytes().count(b"\n"))

    killer = threading.Thread(target=kill_one_worker_after_the_first_record)
    killer.start()
    assert main(["batch", str(listing), "--out", str(out), "--quiet", "--scheduler", cluster.scheduler_address]) == 0
    killer.join()
    assert killed and killed[0] < len(expected), "the worker was killed after the run had ended"
    check_every_pair_once(out, expected)


def test_a_second_run_on_the_same_folder_is_refused(pair_list, tmp_path, capsys):
    import fcntl

    listing, _ = pair_list
    out = tmp_path / "out"
    out.mkdir()
    fd = os.open(out / "run.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another run holds it
        assert main(["batch", str(listing), "--out", str(out), "--quiet"]) == 2
    finally:
        os.close(fd)
    err = capsys.readouterr().err
    assert "in use by another gcnet batch" in err
    assert not (out / RESULTS_FILE).exists() or (out / RESULTS_FILE).read_bytes() == b""


def test_another_runs_records_are_refused(pair_list, tmp_path, capsys):
    listing, _ = pair_list
    out = tmp_path / "out"
    out.mkdir()
    (out / RESULTS_FILE).write_text(json.dumps({"index": 0, "name": "x", "source": "a", "target": "b",
                                                "method": "fpfh", "settings": {}}) + "\n")
    assert main(["batch", str(listing), "--out", str(out), "--quiet"]) == 2
    assert "another run" in capsys.readouterr().err
