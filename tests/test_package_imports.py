"""``import gcnet``: every public submodule is an attribute on first use, and importing the
package (or building the command-line parser) loads neither torch nor Open3D nor the native
extension.

Each check runs in a fresh interpreter: this test process has long imported everything."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import gcnet
import pytest

PACKAGE = Path(gcnet.__file__).parent

# The public submodules, from the package's own folder (pkgutil reads it without importing).
# api, result and threads are reached through what they define (gcnet.register, ...).
SUBMODULES = sorted(m.name for m in pkgutil.iter_modules([str(PACKAGE)])
                    if not m.name.startswith("_") and m.name not in ("api", "result", "threads"))
# The README's entry points: an attribute some submodules must expose once loaded.
ENTRY_POINTS = {"io": "read_points", "estimation": "ransac", "features": "fpfh", "matching": "consistent_voting",
                "geometry": "grid_subsample", "data": "PairFolder", "methods": "get_method",
                "evaluation": "relative_rotation_error", "model": "GCNetConfig", "cli": "main",
                "errors": "FileFormatError"}


HEAVY = ("torch", "open3d", "gcnet._native")


def run_fresh(code: str) -> None:
    """Run ``code`` in a fresh interpreter; its assertions fail the test."""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr


def assert_nothing_heavy_after(code: str) -> None:
    run_fresh(f"import sys\n{code}\nloaded = [m for m in {HEAVY!r} if m in sys.modules]\nassert not loaded, loaded\n")


@pytest.mark.parametrize("name", SUBMODULES)
def test_submodule_is_an_attribute_after_a_plain_import(name):
    attribute = ENTRY_POINTS.get(name)
    probe = f"gcnet.{name}.{attribute}" if attribute else f"gcnet.{name}.__name__"
    code = (f"import sys, types, gcnet\n"
            f"assert 'gcnet.{name}' not in sys.modules, 'loaded before first use'\n"
            f"module = gcnet.{name}\n"
            f"assert isinstance(module, types.ModuleType) and module is sys.modules['gcnet.{name}']\n"
            f"assert {probe} is not None\n")
    run_fresh(code)


def test_every_public_submodule_is_listed():
    # An oracle independent of the lazy table: the package's own folder.
    assert set(ENTRY_POINTS) <= set(SUBMODULES) and "io" in SUBMODULES
    missing = set(SUBMODULES) - set(dir(gcnet))
    assert not missing, f"submodules missing from gcnet's lazy table: {sorted(missing)}"


def test_import_gcnet_loads_nothing_heavy():
    assert_nothing_heavy_after("import gcnet")


def test_the_network_imports_torch_only_when_accessed():
    pytest.importorskip("torch", reason="the learned extra: pip install '.[learned]'")
    run_fresh("import sys, gcnet\n"
              "assert 'torch' not in sys.modules\n"
              "assert callable(gcnet.model.build_model)\n"
              "assert 'torch' in sys.modules\n")


def test_building_the_parser_loads_nothing_heavy():
    # `gcnet --version` must run when the native extension is broken, so building the parser
    # (every sub-command's options, help and choices) may not load it.
    assert_nothing_heavy_after("import gcnet.cli\ngcnet.cli.build_parser()")


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_thing"):
        _ = gcnet.no_such_thing
