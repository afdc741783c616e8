"""The bad-input matrix (issue 16): every public function that reads points or counts, each
argument in turn replaced by a hostile value, in a subprocess.

What must hold for every cell: the interpreter survives (no signal, no std::terminate), and the
call either returns or raises one of the documented error types (ValueError, TypeError,
MemoryError and gcnet's own errors, which are ValueErrors). A crash or any other exception
(IndexError, RuntimeError, pybind's "incompatible function arguments", ...) fails the cell.

Each function's cells run in one subprocess (importing gcnet once); when that process dies, the
test says so with its stderr, so a regression shows as a failed test, never as a dead run. The
deeper checks of the answers (oracles for NaN handling, huge counts, overflow) are in
test_bad_inputs_kernels.py, test_io.py and test_reader_fuzz.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

# Hostile values by the kind of argument they replace (Python source, evaluated in the child).
# Coordinates of no real type, beyond float64's exact integers, or ragged (issue 26's rule, which
# transforms.apply's float64 cast does not follow: it is not given these).
BAD_POINT_TYPES = ["P > 0", "np.full(P.shape, 2**62, np.int64)", "P.astype(np.complex64)", "[[1.0, 2.0, 3.0], [4.0]]"]
ANY_POINTS = ["P_nan", "P_inf", "np.zeros((0, 3))", "P[:, :2]", "P.astype(np.int64)", "P * 1e39", "P.tolist()",
              "None", "'points'", "P[:1]", "np.zeros((5, 3))", "P.T"]
BAD_POINTS = ANY_POINTS + BAD_POINT_TYPES
BAD_COUNTS = ["0", "-1", "2**31", "2**62", "2**64", "1.5", "float('nan')", "None", "'3'", "True"]
BAD_LENGTHS = ["0", "-1.0", "1e100", "float('nan')", "float('inf')", "None", "'0.1'", "2**70"]

# function -> (the call with valid arguments as a template of named slots, {slot: (valid value, kind)})
CALLS = {
    "geometry.grid_subsample": ("geometry.grid_subsample({points}, {voxel})",
                                {"points": ("P", BAD_POINTS), "voxel": ("0.1", BAD_LENGTHS)}),
    "geometry.radius_neighbors": ("geometry.radius_neighbors({queries}, {supports}, {radius}, {limit})",
                                  {"queries": ("P", BAD_POINTS), "supports": ("P", BAD_POINTS),
                                   "radius": ("0.2", BAD_LENGTHS), "limit": ("8", BAD_COUNTS)}),
    "geometry.knn": ("geometry.knn({queries}, {supports}, {k})",
                     {"queries": ("P", BAD_POINTS), "supports": ("P", BAD_POINTS), "k": ("4", BAD_COUNTS)}),
    "geometry.estimate_normals": ("geometry.estimate_normals({points}, {k})",
                                  {"points": ("P", BAD_POINTS), "k": ("16", BAD_COUNTS)}),
    "geometry.ppf": ("geometry.ppf({points}, {normals}, {radius}, {k})",
                     {"points": ("P", BAD_POINTS), "normals": ("N", BAD_POINTS), "radius": ("0.2", BAD_LENGTHS),
                      "k": ("16", BAD_COUNTS)}),
    "geometry.kpconv_pyramid": ("geometry.kpconv_pyramid({points}, None, {voxel}, {levels}, 2.5)",
                                {"points": ("P", BAD_POINTS), "voxel": ("0.05", BAD_LENGTHS),
                                 "levels": ("3", BAD_COUNTS)}),
    "features.fpfh": ("fpfh({points}, {normals}, {radius})",
                      {"points": ("P", BAD_POINTS), "normals": ("N", BAD_POINTS), "radius": ("0.3", BAD_LENGTHS)}),
    "matching.nearest_features": ("matching.nearest_features({queries}, {refs})",
                                  {"queries": ("F", BAD_POINTS), "refs": ("F", BAD_POINTS)}),
    "matching.consistent_voting": ("matching.consistent_voting([F, F], [F, F], {source}, {target}, {distance})",
                                   {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS),
                                    "distance": ("0.1", BAD_LENGTHS)}),
    "estimation.fit_rigid": ("estimation.fit_rigid({source}, {target})",
                             {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS)}),
    "estimation.ransac": ("estimation.ransac({source}, {target}, C, {threshold}, max_iterations={iterations})",
                          {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS),
                           "threshold": ("0.05", BAD_LENGTHS), "iterations": ("1000", BAD_COUNTS)}),
    "estimation.icp_point_to_plane": ("estimation.icp_point_to_plane({source}, {target}, {normals}, None, {threshold})",
                                      {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS),
                                       "normals": ("N", BAD_POINTS), "threshold": ("0.05", BAD_LENGTHS)}),
    "transforms.apply": ("transforms.apply({T}, {points})",
                         {"T": ("np.eye(4)", ["np.full((4, 4), np.nan)", "np.eye(3)", "None", "'T'"]),
                          "points": ("P", ANY_POINTS)}),
    "registration.evaluate_registration": ("registration.evaluate_registration({source}, {target}, np.eye(4), {threshold})",
                                           {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS),
                                            "threshold": ("0.05", BAD_LENGTHS)}),
    "registration.register_descriptors": ("registration.register_descriptors({source}, {target}, F, F, "
                                          "inlier_threshold={threshold})",
                                          {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS),
                                           "threshold": ("0.05", BAD_LENGTHS)}),
    "verification.verify_pose": ("verification.verify_pose({source}, {target}, np.eye(4), {corr}, {corr}, {threshold})",
                                 {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS),
                                  "corr": ("P", BAD_POINTS), "threshold": ("0.05", BAD_LENGTHS)}),
    "register": ("gcnet.register({source}, {target}, voxel_size={voxel}, seed={seed}, num_samples={samples})",
                 {"source": ("P", BAD_POINTS), "target": ("P", BAD_POINTS), "voxel": ("0.1", BAD_LENGTHS),
                  "seed": ("0", BAD_COUNTS), "samples": ("500", BAD_COUNTS)}),
}

CHILD = """
import json, sys, traceback
import numpy as np
import gcnet
from gcnet import estimation, geometry, matching, registration, transforms, verification
from gcnet.errors import GCNetError
from gcnet.features import fpfh

rng = np.random.default_rng(0)
P = rng.random((300, 3))
P_nan = P.copy(); P_nan[7, 1] = np.nan
P_inf = P.copy(); P_inf[3, 0] = np.inf
N = geometry.estimate_normals(P, 16)
F = rng.random((300, 8)).astype(np.float32)
C = np.stack([np.arange(300), np.arange(300)], axis=1)
ALLOWED = (ValueError, TypeError, MemoryError, GCNetError)
for label, call in json.loads(sys.argv[1]):
    try:
        eval(call)
        outcome = "returned"
    except ALLOWED as exc:
        outcome = "refused"
    except Exception as exc:
        outcome = "UNEXPECTED " + type(exc).__name__ + ": " + str(exc)[:300]
    print(json.dumps([label, outcome]), flush=True)
print(json.dumps(["done", "done"]), flush=True)
"""


def _cells(name: str) -> list[tuple[str, str]]:
    template, slots = CALLS[name]
    valid = {slot: value for slot, (value, _) in slots.items()}
    cells = [("valid call", template.format(**valid))]
    for slot, (_, bad_values) in slots.items():
        for bad in bad_values:
            cells.append((f"{slot}={bad}", template.format(**dict(valid, **{slot: bad}))))
    return cells


@pytest.mark.parametrize("name", sorted(CALLS))
def test_no_hostile_argument_crashes_or_raises_an_undocumented_error(name):
    cells = _cells(name)
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD), json.dumps(cells)], capture_output=True,
                          text=True, timeout=600)
    outcomes = dict(json.loads(line) for line in done.stdout.splitlines() if line.startswith("["))
    ran = [label for label, _ in cells if label in outcomes]
    assert "done" in outcomes, (f"{name}: the interpreter died (exit {done.returncode}) after "
                                f"{ran[-1] if ran else 'nothing'}; next cell: {cells[len(ran)][0]}\n{done.stderr[-2000:]}")
    assert outcomes["valid call"] == "returned", f"{name}: the valid call failed: {outcomes['valid call']}"
    unexpected = {label: outcome for label, outcome in outcomes.items() if outcome.startswith("UNEXPECTED")}
    assert not unexpected, f"{name}: {json.dumps(unexpected, indent=1)}"
    # The matrix means something only if most hostile values are refused, not silently used.
    refused = sum(outcome == "refused" for outcome in outcomes.values())
    assert refused >= (len(cells) - 1) // 2, f"{name}: only {refused} of {len(cells) - 1} hostile values refused"
