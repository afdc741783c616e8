"""The gcnet command line: --version, demo, and main() without arguments."""

from __future__ import annotations

import subprocess
import sys

import gcnet
import numpy as np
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
