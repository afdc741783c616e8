"""gcnet.register_many (issue 28): the input order, one pair's failure kept to that pair, and the
poses of a Dask run (a LocalCluster of worker processes on 127.0.0.1) bit-identical to the
in-process run's. The oracle is gcnet.register called pair by pair, and each pair's known pose."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import gcnet
from gcnet.batch import parse_scheduler
from gcnet.data.synthetic import indoor_pair

SEEDS = (1, 2, 3)  # three 3DMatch-like pairs the default registration solves (tests/test_register.py)


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    """[(source path, target path, T_target_source)] of small synthetic indoor pairs."""
    root = tmp_path_factory.mktemp("pairs")
    out = []
    for seed in SEEDS:
        source, target, T, _ = indoor_pair(seed)
        np.save(root / f"s{seed}.npy", source)
        np.save(root / f"t{seed}.npy", target)
        out.append((str(root / f"s{seed}.npy"), str(root / f"t{seed}.npy"), T))
    return out


@pytest.fixture(scope="module")
def in_process(pair_files):
    return gcnet.register_many([(s, t) for s, t, _ in pair_files], progress=False)


def rotation_error_deg(T, T_true) -> float:
    cos = (np.trace(T[:3, :3].T @ T_true[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def test_in_process_is_register_pair_by_pair_in_input_order(pair_files, in_process):
    assert len(in_process) == len(pair_files)
    for (source, target, T), result in zip(pair_files, in_process):
        single = gcnet.register(source, target)
        assert np.array_equal(result.transformation, single.transformation)
        assert result.score == single.score and result.converged
        assert rotation_error_deg(result.transformation, T) < 5.0
        assert np.linalg.norm(result.transformation[:3, 3] - T[:3, 3]) < 0.2


def test_arrays_and_paths_give_the_same_poses(pair_files, in_process):
    arrays = [(np.load(s), np.load(t)) for s, t, _ in pair_files[:1]]
    (result,) = gcnet.register_many(arrays, progress=False)
    assert np.array_equal(result.transformation, in_process[0].transformation)


@pytest.mark.slow
def test_local_cluster_gives_the_in_process_poses_bit_for_bit(pair_files, in_process):
    pytest.importorskip("distributed")
    pairs = [(s, t) for s, t, _ in pair_files]
    distributed_results = gcnet.register_many(pairs, scheduler="local:2", progress=False)
    for a, b in zip(in_process, distributed_results):
        assert np.array_equal(a.transformation, b.transformation)
        assert a.score == b.score and a.converged == b.converged


def test_scheduler_address_gives_the_same_poses_and_sets_the_workers_threads(cluster, pair_files, in_process):
    import distributed

    pairs = [(s, t) for s, t, _ in pair_files][::-1]  # reversed: the order is the input's, not completion's
    results = gcnet.register_many(pairs, scheduler=cluster.scheduler_address, progress=False, num_threads=1)
    for a, b in zip(in_process[::-1], results):
        assert np.array_equal(a.transformation, b.transformation)
    with distributed.Client(cluster.scheduler_address) as client:
        threads = client.run(gcnet.get_num_threads)
    assert sorted(threads.values()) == [1, 1]  # the plugin's num_threads=1 on each worker


def test_a_failing_pair_is_that_pairs_result_on_a_cluster(cluster, pair_files, in_process, tmp_path):
    source, target, _ = pair_files[0]
    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(b"not a numpy file")
    pairs = [(str(tmp_path / "missing.npy"), target), (source, target), (garbage, target)]
    results = gcnet.register_many(pairs, scheduler=cluster.scheduler_address, progress=False)
    assert [r.converged for r in results] == [False, True, False]
    assert "missing.npy" in results[0].info["reason"] and "FileNotFoundError" in results[0].info["reason"]
    assert "garbage.npy" in results[2].info["reason"]
    assert np.array_equal(results[1].transformation, in_process[0].transformation)
    assert np.array_equal(results[0].transformation, np.eye(4)) and results[0].score == 0.0


def test_a_failing_pair_in_process_too(pair_files):
    source, target, _ = pair_files[0]
    results = gcnet.register_many([(source, target), (np.zeros((2, 3)), target)], progress=False, voxel_size=0.05)
    assert results[0].converged and not results[1].converged
    assert "at least 3 points" in results[1].info["reason"]


@pytest.mark.parametrize("value", ["local:0", "local:x", "local:", "localhost:8786", "tcp://", ""])
def test_bad_scheduler_is_refused_naming_it(value):
    with pytest.raises(ValueError, match="scheduler"):
        parse_scheduler(value)


def test_scheduler_spellings():
    assert parse_scheduler(None).kind == "inprocess"
    assert (parse_scheduler("local:3").kind, parse_scheduler("local:3").workers) == ("local", 3)
    assert parse_scheduler("tcp://10.0.0.1:8786").address == "tcp://10.0.0.1:8786"
    with pytest.raises(TypeError, match="scheduler"):
        parse_scheduler(2)


def test_a_pair_that_is_not_a_pair_is_refused_naming_it():
    with pytest.raises(ValueError, match=r"pairs\[1\]"):
        gcnet.register_many([(np.zeros((5, 3)), np.zeros((5, 3))), "abc"], progress=False)


def test_without_dask_the_one_line_missing_extra_error_and_no_dask_at_import():
    code = ("import sys\nsys.modules['distributed'] = None\nsys.modules['dask'] = None\n"
            "import gcnet, gcnet.batch, gcnet.cli\ngcnet.cli.build_parser()\n"
            "from gcnet.extras import MissingExtraError\n"
            "import numpy as np\n"
            "try:\n    gcnet.register_many([(np.zeros((5, 3)), np.zeros((5, 3)))], scheduler='local:1',\n"
            "                        progress=False)\n"
            "except MissingExtraError as exc:\n    print('MISSING', exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "MISSING" in out.stdout and "pip install 'gcnet[distributed]'" in out.stdout


def test_importing_gcnet_batch_does_not_import_dask():
    code = ("import sys, gcnet.batch, gcnet.cli\ngcnet.cli.build_parser()\n"
            "assert 'distributed' not in sys.modules and 'dask' not in sys.modules")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_local_n_gives_each_worker_cores_over_n_threads():
    pytest.importorskip("distributed")
    import os

    from gcnet.batch import map_on_dask

    threads = list(map_on_dask(gcnet.get_num_threads, [()] * 4, scheduler="local:2", failed=lambda call, exc: exc))
    assert threads == [max(1, (os.cpu_count() or 1) // 2)] * 4


def test_a_task_whose_workers_keep_dying_is_that_tasks_failure():
    distributed = pytest.importorskip("distributed")
    import os

    import dask

    from gcnet.batch import map_on_dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=":0") as local:
        # os._exit(3) ends the worker process mid-task, as a crash or the OOM killer would
        (outcome,) = map_on_dask(os._exit, [(3,)], scheduler=local.scheduler_address,
                                 failed=lambda call, exc: ("failed", call, type(exc).__name__))
    assert outcome == ("failed", (3,), "KilledWorker")


def test_an_unknown_method_is_refused_before_any_pair(pair_files):
    with pytest.raises(ValueError, match="method must be one of .*fpfh-gc.* got 'fpfh-gx'"):
        gcnet.register_many([(s, t) for s, t, _ in pair_files], method="fpfh-gx", progress=False)
