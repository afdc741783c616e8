"""``gcnet eval --scheduler`` (issue 28): run_evaluation on a Dask LocalCluster (127.0.0.1) gives
the in-process records' poses bit for bit, resumes into the same folder, and refuses both
--workers and --scheduler at once."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcnet.cli import main
from gcnet.data.synthetic import indoor_pair
from gcnet.evaluation.runner import PAIRS_FILE, run_evaluation


class BrokenPair(Exception):
    pass


class Pairs:
    """Three synthetic rooms and one pair that cannot be read (it raises)."""

    names = ["room1", "room2", "broken", "room3"]

    def __init__(self):
        self.items = [indoor_pair(1), indoor_pair(2), None, indoor_pair(3)]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, index):
        if self.items[index] is None:
            raise BrokenPair("pair 2 is unreadable")
        return self.items[index]


@pytest.fixture(scope="module")
def dataset():
    return Pairs()


def estimates(out) -> dict:
    records = [json.loads(line) for line in (out / PAIRS_FILE).read_text().splitlines()]
    assert len({r["name"] for r in records}) == len(records)  # nothing twice
    return {r["name"]: r for r in records}


@pytest.mark.slow
def test_eval_on_a_cluster_gives_the_in_process_poses_bit_for_bit(dataset, cluster, tmp_path):
    run_evaluation(dataset, "fpfh-gc", tmp_path / "here", progress=False, plots=False)
    there = run_evaluation(dataset, "fpfh-gc", tmp_path / "there", progress=False, plots=False,
                           scheduler=cluster.scheduler_address)
    a, b = estimates(tmp_path / "here"), estimates(tmp_path / "there")
    assert sorted(a) == sorted(b) == sorted(Pairs.names)
    for name in ("room1", "room2", "room3"):
        assert a[name]["T_est"] is not None and a[name]["success"]
        assert np.array_equal(np.array(a[name]["T_est"]), np.array(b[name]["T_est"]))
    assert "pair 2 is unreadable" in b["broken"]["error"] and not b["broken"]["success"]
    assert there["scheduler"] == cluster.scheduler_address
    assert [r["name"] for r in there["records"]] == Pairs.names


def test_eval_on_a_cluster_resumes_the_missing_pairs_only(dataset, cluster, tmp_path):
    out = tmp_path / "out"
    run_evaluation(dataset, "fpfh-gc", out, progress=False, plots=False, limit=2)
    first = (out / PAIRS_FILE).read_bytes()
    run_evaluation(dataset, "fpfh-gc", out, progress=False, plots=False, scheduler=cluster.scheduler_address)
    assert (out / PAIRS_FILE).read_bytes().startswith(first)
    assert sorted(estimates(out)) == sorted(Pairs.names)


def test_workers_and_scheduler_together_are_refused(dataset, tmp_path, capsys):
    with pytest.raises(ValueError, match="workers .* or scheduler"):
        run_evaluation(dataset, "fpfh-gc", tmp_path / "out", workers=2, scheduler="local:2", progress=False)
    assert main(["eval", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--scheduler", "local:0"]) == 2
    assert "scheduler 'local:N' needs a positive whole N" in capsys.readouterr().err
