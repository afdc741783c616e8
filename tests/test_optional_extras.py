"""torch and Open3D are optional extras: the classical layers import and run with both blocked,
and a feature that needs a missing extra says which pip command installs it."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "gcnet"

# The layers that must not import torch or Open3D at module level (issue 14, part 8).
CLASSICAL_MODULES = [
    "gcnet", "gcnet.data", "gcnet.data.pair_folder", "gcnet.data.threedmatch", "gcnet.data.kitti", "gcnet.data.mvp",
    "gcnet.data.synthetic", "gcnet.data.overlap", "gcnet.geometry", "gcnet.matching", "gcnet.estimation",
    "gcnet.registration", "gcnet.methods", "gcnet.methods.fpfh", "gcnet.methods.gcnet", "gcnet.methods.open3d_fpfh",
    "gcnet.methods.authors_ransac", "gcnet.io", "gcnet.evaluation", "gcnet.evaluation.runner",
    "gcnet.evaluation.metrics", "gcnet.transforms", "gcnet.cli",
]


def _run_blocked(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter where importing torch or open3d fails."""
    prelude = "import sys\nsys.modules['torch'] = None\nsys.modules['open3d'] = None\n"
    return subprocess.run([sys.executable, "-c", prelude + textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=300)


def test_classical_layers_import_without_torch_or_open3d():
    cli_modules = sorted(f"gcnet.cli.{p.stem}" for p in (PACKAGE / "cli").glob("*.py") if p.stem != "__init__")
    modules = CLASSICAL_MODULES + cli_modules
    out = _run_blocked(f"""
        import importlib
        for name in {modules!r}:
            importlib.import_module(name)
        print("imported", len({modules!r}))
    """)
    assert out.returncode == 0, out.stderr
    assert "imported" in out.stdout


def test_classical_registration_and_cli_run_without_torch_or_open3d(tmp_path):
    out = _run_blocked(f"""
        import numpy as np
        import gcnet
        from gcnet.cli import main
        rng = np.random.default_rng(0)
        # three walls of a room corner and a box off its diagonal (a box on it would make the scene
        # 3-fold symmetric: a 120 deg turn fits as well), in the frame of a sensor in the room
        # (at 0.9, 0.8, 0.7), as scans are; the target's sensor moved and turned a little
        pts = rng.uniform(0, 1, size=(20000, 3))
        pts[np.arange(20000), rng.integers(0, 3, 20000)] = 0.0
        box = rng.uniform((0.2, 0.5, 0.0), (0.45, 0.8, 0.3), size=(4000, 3))
        side = rng.integers(0, 3, 4000)
        box[np.arange(4000), side] = np.array([0.45, 0.8, 0.3])[side]
        pts = np.concatenate([pts, box]) - [0.9, 0.8, 0.7]
        theta = 0.3
        T = np.eye(4)
        T[:3, :3] = [[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]]
        T[:3, 3] = [0.1, -0.2, 0.05]
        target = pts @ T[:3, :3].T + T[:3, 3]
        result = gcnet.register(pts, target, voxel_size=0.03)
        print("converged", result.converged, "error", float(np.abs(result.transformation - T).max()))
        np.save({str(tmp_path / "s.npy")!r}, pts)
        np.save({str(tmp_path / "t.npy")!r}, target)
        code = main(["register", {str(tmp_path / "s.npy")!r}, {str(tmp_path / "t.npy")!r}, "--voxel-size", "0.03",
                     "--json"])
        print("cli exit", code)
    """)
    assert out.returncode == 0, out.stderr
    assert "converged True" in out.stdout and "cli exit 0" in out.stdout, out.stdout
    error = float(out.stdout.split("error ")[1].split()[0])
    assert error < 0.02


@pytest.mark.parametrize("method, extra, options", [
    ("gcnet", "learned", {"weights": "model.pt"}),
    ("open3d-fpfh", "open3d", {}),
])
def test_a_missing_extra_is_one_clear_error(method, extra, options):
    out = _run_blocked(f"""
        from gcnet import methods
        from gcnet.extras import MissingExtraError
        try:
            methods.get_method({method!r}, **{options!r})
        except MissingExtraError as exc:
            print("MESSAGE", exc)
    """)
    assert out.returncode == 0, out.stderr
    assert "MESSAGE" in out.stdout and f"pip install 'gcnet[{extra}]'" in out.stdout, out.stdout


def _imported_modules(path: Path) -> set[str]:
    """Every module a file imports at any level, resolved to absolute gcnet.* names."""
    tree = ast.parse(path.read_text())
    package = ".".join(("gcnet",) + path.relative_to(PACKAGE).parent.parts)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


def test_no_data_module_imports_the_model_or_torch():
    for path in sorted((PACKAGE / "data").glob("*.py")):
        imported = _imported_modules(path)
        bad = sorted(n for n in imported if n == "torch" or n.startswith(("torch.", "gcnet.model", "open3d")))
        assert not bad, f"{path.name} imports {bad}"


@pytest.mark.parametrize("argv", [["train", "--data", "x"], ["convert-weights", "a.pth", "b.pt"],
                                  ["register", "a.npy", "b.npy", "--method", "gcnet", "--weights", "w.pt"]])
def test_a_command_that_needs_a_missing_extra_says_which_in_one_line(argv, tmp_path):
    import numpy as np

    for name in ("a.npy", "b.npy"):
        np.save(tmp_path / name, np.random.default_rng(0).normal(size=(100, 3)))
    out = _run_blocked(f"""
        import os, sys
        os.chdir({str(tmp_path)!r})
        from gcnet.cli import main
        sys.exit(main({argv!r}))
    """)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'gcnet[learned]'" in lines[0], out.stderr
