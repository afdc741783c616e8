"""The C++ core's own tests (csrc/tests, ctest): configured on their own, without Python, into a
temporary build folder, built and run; every ctest case must pass.

They need CMake and a C++17 compiler (with Eigen, nanoflann and OpenMP, as the package build
does). Missing tools fail this test rather than skip it, so a run without them cannot pass
for a green one.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
INSTALL_HINT = "install CMake with `pip install cmake` (it puts cmake and ctest into the environment)"


def find_tool(name: str) -> str:
    """`name` on PATH, else beside this interpreter (a virtual environment's bin, where the pip
    package `cmake` installs it)."""
    found = shutil.which(name)
    if found:
        return found
    beside = Path(sys.executable).parent / name
    if beside.exists():
        return str(beside)
    pytest.fail(f"{name} not found on PATH nor beside {sys.executable}: {INSTALL_HINT}")


def run_step(what: str, command: list[str], cwd: Path, timeout: float) -> str:
    """Runs one step; on failure, fails the test with the step's whole output."""
    try:
        done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{what} took more than {timeout:.0f} s: {' '.join(command)}\n{e.stdout or ''}{e.stderr or ''}")
    output = done.stdout + done.stderr
    if done.returncode != 0:
        hint = ""
        if "CMAKE_CXX_COMPILER" in output or "No CMAKE_" in output:
            hint = f"\nno C++ compiler found: install one (g++ or clang++), and {INSTALL_HINT}"
        pytest.fail(f"{what} failed (exit {done.returncode}): {' '.join(command)}{hint}\n{output}")
    return output


def test_core_ctest_suite_passes(tmp_path):
    cmake = find_tool("cmake")
    ctest = find_tool("ctest")
    build = tmp_path / "build"
    run_step("configure", [cmake, "-S", str(REPO), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                           "-DGCNET_BUILD_PYTHON=OFF", "-DGCNET_BUILD_TESTS=ON"], tmp_path, timeout=300)
    # Only the tests (and the core they link): the Python extension is off anyway.
    run_step("build", [cmake, "--build", str(build), "--target", "gcnet_tests", "-j", "2"], tmp_path, timeout=1800)
    # From inside the build folder: older ctest has no --test-dir.
    output = run_step("ctest", [ctest, "--output-on-failure"], build, timeout=600)
    # "100% tests passed out of 5" (older ctest: "100% tests passed, 0 tests failed out of 5")
    summary = re.search(r"(\d+)% tests passed(?:, \d+ tests? failed)? out of (\d+)", output)
    assert summary, output
    assert summary.group(1) == "100" and int(summary.group(2)) >= 5, output  # every case ran and passed
