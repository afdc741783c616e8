"""Shared fixtures for the geometry kernel tests.

Helpers live beside this file: ``oracles.py`` (numpy / scipy reference implementations and
checkers) and ``strategies.py`` (hypothesis point-cloud generators). pytest puts this folder on
``sys.path`` (rootdir-relative import mode), so test modules import them by name.
"""

from __future__ import annotations

import ast
import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# One modest profile for the whole suite: no per-example deadline (the kernels start OpenMP
# teams and the first call pays for it) and few enough examples to stay within minutes on 2 cores.
settings.register_profile(
    "gcnet",
    deadline=None,
    max_examples=60,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.register_profile("gcnet-quick", parent=settings.get_profile("gcnet"), max_examples=15)
settings.register_profile("gcnet-thorough", parent=settings.get_profile("gcnet"), max_examples=500)
settings.load_profile(os.environ.get("GCNET_HYPOTHESIS_PROFILE", "gcnet"))

# Without an optional extra (a plain `pip install .`), the test modules that import it at the
# top (torch: the model, training, the learned method) are not collected; the header says so.
_EXTRA_OF = {"torch": "learned", "open3d": "open3d"}
_MISSING = {module for module in _EXTRA_OF if importlib.util.find_spec(module) is None}
_NEEDS_TORCH = ("gcnet.model", "gcnet.train")


def _top_level_needs(path: Path) -> set[str]:
    needs = set()
    for node in ast.parse(path.read_text()).body:
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module or ""] if isinstance(node, ast.ImportFrom) else []
        for name in names:
            root = name.split(".")[0]
            if root in _EXTRA_OF:
                needs.add(root)
            if name.startswith(_NEEDS_TORCH):
                needs.add("torch")
    return needs


collect_ignore = sorted(p.name for p in Path(__file__).parent.glob("test_*.py") if _top_level_needs(p) & _MISSING)


def pytest_report_header(config):
    if collect_ignore:
        extras = ", ".join(sorted(f"{m} (pip install '.[{_EXTRA_OF[m]}]')" for m in _MISSING))
        return f"not installed: {extras}; not collected: {', '.join(collect_ignore)}"
    return None


REPO_ROOT = Path(__file__).resolve().parent.parent
# The shared data folder sits beside the checkout: <repo>/../shared/data.
DATA_DIR = REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA_DIR.is_dir():
        pytest.skip(f"shared data folder not found at {DATA_DIR}")
    return DATA_DIR


@pytest.fixture(scope="session")
def real_pair(data_dir):
    """(source, target) float32 (N, 3) clouds of one real 3DMatch pair."""
    pairs = data_dir / "pairs"
    preferred = ["3dmatch-redkitchen-6-0", "3dmatch-redkitchen-5-0", "3dmatch-hotel3-15-8"]
    candidates = [pairs / name for name in preferred] + (sorted(pairs.iterdir()) if pairs.is_dir() else [])
    for folder in candidates:
        if (folder / "source.npy").is_file() and (folder / "target.npy").is_file():
            source = np.load(folder / "source.npy")
            target = np.load(folder / "target.npy")
            return source, target
    pytest.skip(f"no scan pair with source.npy/target.npy under {pairs}")


@pytest.fixture
def restore_num_threads():
    """Put the process-wide default thread count back after the test, whatever it did."""
    import gcnet

    before = gcnet.get_num_threads()
    gcnet.set_num_threads(None)
    all_cores = gcnet.get_num_threads()
    # get_num_threads reports the resolved count; "all cores" is restored as None (0), not as a
    # pinned number, so the process default keeps following the machine.
    restore = None if before == all_cores else before
    gcnet.set_num_threads(restore)
    yield before
    gcnet.set_num_threads(restore)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
