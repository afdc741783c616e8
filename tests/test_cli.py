"""The gcnet command line: --version, demo, and main() without arguments."""

from __future__ import annotations

import json
import subprocess
import sys

import gcnet
import numpy as np
import pytest
from gcnet import cli


def run_gcnet(*args, cwd, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "gcnet", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


def test_version(tmp_path):
    result = run_gcnet("--version", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == f"gcnet {gcnet.__version__}"
    assert "native extension: loaded" in result.stdout
    assert "NOT loaded" not in result.stdout


def test_demo(tmp_path):
    result = run_gcnet("demo", "--seed", "1", "--out", "pair.png", cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "result: OK" in result.stdout
    png = (tmp_path / "pair.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_demo_bad_argument_is_an_error(tmp_path):
    result = run_gcnet("demo", "--seed", "many", cwd=tmp_path)
    assert result.returncode != 0
    assert "--seed" in result.stderr


def test_main_without_arguments_prints_help(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert "usage: gcnet" in out and "demo" in out


def test_main_demo_reports_the_true_error(capsys, tmp_path):
    # The printed errors must match an independent comparison with the ground truth.
    from scipy.spatial.transform import Rotation

    from gcnet.data.synthetic import indoor_pair

    assert cli.main(["demo", "--seed", "2", "--out", str(tmp_path / "d.png")]) == 0
    out = capsys.readouterr().out
    printed = float(out.split("rotation error ")[1].split(" deg")[0])
    source, target, T_gt, _ = indoor_pair(2, overlap=(0.4, 0.8))
    T = gcnet.register(source, target, seed=2).transformation
    angle = np.degrees(Rotation.from_matrix(T[:3, :3] @ T_gt[:3, :3].T).magnitude())
    assert abs(printed - angle) < 0.01
    assert angle < 15


# -------------------------------------------------------------------------------- register --json


def numpy_typed_result(source, target):
    """A result whose fields hold numpy scalars, as methods built on numpy produce them."""
    from gcnet.result import RegistrationResult

    T = np.eye(4)
    T[:3, 3] = [0.5, -1.0, 2.0]
    return RegistrationResult(
        transformation=T, fitness=np.float32(0.75), inlier_rmse=np.float64(0.01),
        correspondences=np.array([[0, 1], [1, 2], [2, 0]], np.int64), inlier_mask=np.array([True, False, True]),
        num_iterations=np.int64(42), converged=np.bool_(True), timings={"ransac": np.float32(0.5)},
        info={"voxel_size": 0.05, "points": np.zeros((2, 3)), "method": "numpy-typed"})


@pytest.fixture
def cloud_files(tmp_path, rng):
    source = rng.random((200, 3))
    np.save(tmp_path / "source.npy", source)
    np.save(tmp_path / "target.npy", source + [0.5, -1.0, 2.0])
    return str(tmp_path / "source.npy"), str(tmp_path / "target.npy")


def check_json_is_the_result(printed: str, result) -> None:
    payload = json.loads(printed)
    for key, value in payload.items():
        assert hasattr(result, key), f"JSON key {key!r} is not a RegistrationResult attribute"
        expected = getattr(result, key)
        if key == "info":  # arrays are left out of the JSON; the rest is the attribute's
            expected = {k: v for k, v in expected.items() if not isinstance(v, np.ndarray)}
        if isinstance(expected, np.ndarray):
            np.testing.assert_array_equal(np.asarray(value), expected)
        else:  # JSON round-trips floats exactly
            assert value == expected, key
    assert {"T_target_source", "converged", "num_inliers", "num_correspondences"} <= set(payload)


def test_register_json_keys_are_result_attributes_with_their_values(cloud_files, capsys):
    from gcnet import methods

    returned = []

    def factory(**options):
        def method(source, target):
            returned.append(numpy_typed_result(source, target))
            return returned[-1]
        return method

    methods.register_method("numpy-typed", factory)
    try:
        assert cli.main(["register", *cloud_files, "--method", "numpy-typed", "--json"]) == 0, capsys.readouterr().err
    finally:
        methods.unregister_method("numpy-typed")
    check_json_is_the_result(capsys.readouterr().out, returned[0])


def test_register_json_of_a_real_run(cloud_files, capsys, monkeypatch):
    from gcnet import api

    returned = []
    real_register = api.register

    def spy(*args, **kwargs):
        returned.append(real_register(*args, **kwargs))
        return returned[-1]

    monkeypatch.setattr(api, "register", spy)
    assert cli.main(["register", *cloud_files, "--json", "--seed", "3"]) in (0, 1)
    check_json_is_the_result(capsys.readouterr().out, returned[0])
