"""The gcnet command line: --version, demo, and main() without arguments."""

from __future__ import annotations

import subprocess
import sys

import gcnet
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
    result = run_gcnet("demo", "--points", "20000", cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "result: OK" in result.stdout


def test_demo_bad_argument_is_an_error(tmp_path):
    result = run_gcnet("demo", "--points", "many", cwd=tmp_path)
    assert result.returncode != 0
    assert "--points" in result.stderr


def test_main_without_arguments_prints_help(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert "usage: gcnet" in out and "demo" in out


def test_main_demo_in_process(capsys):
    assert cli.main(["demo", "--points", "20000", "--seed", "3"]) == 0
    assert "result: OK" in capsys.readouterr().out
