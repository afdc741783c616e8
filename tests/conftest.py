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


def _not_collected() -> str | None:
    if collect_ignore:
        extras = ", ".join(sorted(f"{m} (pip install '.[{_EXTRA_OF[m]}]')" for m in _MISSING))
        return f"not installed: {extras}; not collected: {', '.join(collect_ignore)}"
    return None


def pytest_report_header(config):
    return _not_collected()


def pytest_terminal_summary(terminalreporter):
    # -q hides the header: the line goes at the end too, where every verbosity shows it
    line = _not_collected()
    if line:
        terminalreporter.write_line(line)


REPO_ROOT = Path(__file__).resolve().parent.parent
# The shared data folder sits beside the checkout: <repo>/../shared/data. It is optional: the
# oracle tests that only need *a* realistic input also run on a synthetic one made here
# (tests/synthetic_sources.py); what needs the real files says, when it skips, what it would run.
DATA_DIR = REPO_ROOT.parent / "shared" / "data"
# The pair the single-pair tests read (its README: 3DMatch 7-scenes-redkitchen, fragments 6 -> 0).
REAL_PAIR = "3dmatch-redkitchen-6-0"


def needs_shared_data(what: str, *relative: str) -> Path:
    """``DATA_DIR / relative...``, or a skip whose message says what would run with it.

    ``what`` completes "would ...": e.g. ``needs_shared_data("compare FPFH with Open3D on the
    3DMatch fragment", "pairs", REAL_PAIR)``. The one place that decides how a missing shared
    data folder (or a missing entry in it) is reported.
    """
    if not DATA_DIR.is_dir():
        pytest.skip(f"needs ../shared/data (not found at {DATA_DIR}): would {what}")
    path = DATA_DIR.joinpath(*relative)
    if not path.exists():
        pytest.skip(f"needs {Path('../shared/data', *relative)} (not in {DATA_DIR}): would {what}")
    return path


def _what_the_test_does(node) -> str:
    """A test's own description, for a skip message: its docstring's first line, else its name."""
    function = getattr(node, "function", None)
    doc = (getattr(function, "__doc__", None) or "").strip()
    summary = doc.split("\n\n")[0].replace("\n", " ").strip() if doc else ""
    name = getattr(node, "originalname", None) or node.name
    return f"run {name}" + (f" ({summary})" if summary else "")


@pytest.fixture
def data_dir(request) -> Path:
    """The shared data folder; without it the test skips, saying what it would have run.

    Function-scoped so that each test's skip names that test (a wider-scoped fixture's skip is
    cached and would repeat the first test's message). Fixtures of wider scope call
    :func:`needs_shared_data` themselves, with their own description.
    """
    return needs_shared_data(_what_the_test_does(request.node))


def read_real_pair(name: str, what: str):
    """``(source, target, T_target_source)`` of ``pairs/<name>``, or a skip saying ``what``."""
    folder = needs_shared_data(what, "pairs", name)
    return (np.load(folder / "source.npy"), np.load(folder / "target.npy"),
            np.loadtxt(folder / "T_target_source.txt"))


# The sources of the data fixtures below: "synthetic" is made where the tests run and runs
# everywhere; "shared" reads ../shared/data, and skips without it saying what it would run.
SOURCES = ["synthetic", "shared"]


@pytest.fixture(scope="session", params=SOURCES)
def scan_pair(request):
    """(source, target) float32 (N, 3) fragments of a 3DMatch-like pair, from two sources: a
    synthetic indoor pair made here (tests/synthetic_sources.py), and the real 3DMatch pair
    redkitchen 6 -> 0 from ../shared/data (skipped without it)."""
    if request.param == "synthetic":
        import synthetic_sources

        source, target, _, _ = synthetic_sources.indoor_fragments()
        return source, target
    source, target, _ = read_real_pair(REAL_PAIR, f"run this test on the real 3DMatch pair {REAL_PAIR} as well")
    return source, target


# The real benchmark ground truth (data/README.md): 8 scenes, 1,623 (3DMatch) and 1,781 (3DLoMatch)
# pairs, of which 1,279 and 1,726 are not consecutive fragments (the ones the recall evaluates).
REAL_BENCHMARK = {"3DMatch": {"scenes": 8, "pairs": 1623, "evaluated": 1279},
                  "3DLoMatch": {"scenes": 8, "pairs": 1781, "evaluated": 1726}}


@pytest.fixture(scope="session", params=SOURCES)
def benchmark_gt(request, tmp_path_factory):
    """``(root, truth)``: a folder holding ``{3DMatch,3DLoMatch}/<scene>/gt.log, gt.info,
    gt_overlap.log``. "synthetic": written here in the published text layout, with ``truth`` the
    values written (tests/synthetic_sources.py); "shared": the official files of
    ../shared/data/3dmatch-benchmark-gt, ``truth`` None (their counts are REAL_BENCHMARK)."""
    if request.param == "synthetic":
        import synthetic_sources

        root = tmp_path_factory.mktemp("benchmark-gt")
        return root, synthetic_sources.write_benchmark_gt(root)
    root = needs_shared_data("read the official 3DMatch / 3DLoMatch benchmark ground truth as well (gt.log, "
                             "gt.info, gt_overlap.log of the 8 test scenes, 1,623 / 1,781 pairs)",
                             "3dmatch-benchmark-gt")
    return root, None


@pytest.fixture(scope="session", params=SOURCES)
def pair_folder(request, tmp_path_factory):
    """``(root, truth)``: a folder of pairs in shared/data's layout (source.npy, target.npy,
    T_target_source.txt, meta.json). "synthetic": written here with numpy, ``truth`` a
    synthetic_sources.PairFolderTruth; "shared": ../shared/data/pairs, ``truth`` None."""
    if request.param == "synthetic":
        import synthetic_sources

        root = tmp_path_factory.mktemp("pairs")
        return root, synthetic_sources.write_pair_folder(root)
    return needs_shared_data("read the 6 real pairs of ../shared/data/pairs as well (3DMatch, 3DLoMatch, "
                             "LiDAR, bunny)", "pairs"), None


@pytest.fixture(scope="session", params=SOURCES)
def correspondence_set(request, tmp_path_factory):
    """``(folder, truth)``: corr.txt, label.txt and GTmat.txt in the layout of the 3DLoMatch MAC
    demo. "synthetic": 6,000 correspondences, 90 inliers, written here (``truth`` what was
    written); "shared": ../shared/data/correspondences/3dlomatch-mac-demo, ``truth`` None."""
    if request.param == "synthetic":
        import synthetic_sources

        folder = tmp_path_factory.mktemp("correspondences")
        return folder, synthetic_sources.write_correspondences(folder)
    return needs_shared_data("use the real 3DLoMatch correspondences as well (6,614, 85 labelled inliers)",
                             "correspondences", "3dlomatch-mac-demo"), None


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


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster (2 worker processes, one task each, on 127.0.0.1) shared by a module of the
    batch engine's tests: its start costs seconds."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0") as local:
        yield local
