"""``gcnet.register_multiway``: many clouds into one frame (issue 29).

The pairs (:mod:`.edges`) are registered on the batch engine (:func:`gcnet.batch.iter_register`,
in this process or on Dask through ``scheduler``), each becomes an :class:`~.result.Edge` with
its score and information matrix, and :func:`.solve.solve_multiway` builds and optimises the
pose graph, switching off what disagrees.
"""

from __future__ import annotations

import os
import time
from typing import Callable

import numpy as np

from .._inputs import as_cloud
from ..verification import DEFAULT_MIN_SCORE, check_min_score
from .edges import ALL_PAIRS_UP_TO, VOXEL_METHODS, common_voxel_size, loop_candidates, make_edge, sequence_pairs
from .ambiguity import judge_blocks, runs_to_judge
from .candidates import confirm_candidates
from .pose_graph import OPTIMIZERS
from .refine import FineClouds, fine_voxel_size, graph_edges
from .refine import refine_edges as refine_used_edges
from .result import Edge, MultiwayResult
from .solve import DEFAULT_ROTATION_TOLERANCE, chain_poses, check_pairs, solve_multiway, trust_reason

__all__ = ["register_multiway", "register_edges", "load_clouds", "run_multiway", "multiway_options", "refine_and_solve"]


def load_clouds(clouds) -> tuple[list, list]:
    """(the inputs as the batch engine takes them: paths stay paths, (N, 3) float64 arrays of every
    cloud). Fewer than 2 clouds, or a cloud that is no point set, is a ValueError / TypeError
    naming ``clouds[k]``."""
    if isinstance(clouds, (str, os.PathLike, np.ndarray)) or not hasattr(clouds, "__len__"):
        raise TypeError(f"clouds must be a list of clouds (arrays or paths), got {type(clouds).__name__}")
    clouds = list(clouds)
    if len(clouds) < 2:
        raise ValueError(f"clouds must hold at least 2 clouds, got {len(clouds)}")
    arrays = [as_cloud(c, f"clouds[{k}]") for k, c in enumerate(clouds)]
    inputs = [c if isinstance(c, (str, os.PathLike)) else a for c, a in zip(clouds, arrays)]
    return inputs, arrays


def register_edges(inputs, arrays, pairs, *, method: str = "fpfh-gc", scheduler=None, optimizer: str = "gtsam",
                   on_edge: Callable[[Edge], None] | None = None, **options) -> list[Edge]:
    """Register each (i, j) of ``pairs`` (``register(clouds[j], clouds[i])``, so the pose is
    ``T_i_j``) through the batch engine; the edges in the order they complete. ``on_edge`` is
    called with each new edge (the CLI records it)."""
    from ..batch import iter_register

    pairs = list(pairs)
    tasks = [(k, inputs[j], inputs[i]) for k, (i, j) in enumerate(pairs)]
    edges = []
    for k, result, seconds in iter_register(tasks, method=method, scheduler=scheduler, **options):
        i, j = pairs[k]
        started = time.perf_counter()
        rivals = (result.info.get("verification") or {}).get("symmetry_rival_poses") or ()
        edge = make_edge(i, j, result.transformation, result.score, result.converged, result.info.get("reason"),
                         result.info.get("voxel_size"), arrays, optimizer, seconds, rivals)
        edge.information_seconds = time.perf_counter() - started
        edges.append(edge)
        if on_edge:
            on_edge(edge)
    return edges


def _progress(enabled: bool):
    from ..evaluation.runner import _progress as bar

    return bar(enabled)


def register_multiway(clouds, *, method: str = "fpfh-gc", edges="auto", scheduler=None,
                      min_score: float = DEFAULT_MIN_SCORE, optimizer: str = "gtsam", progress: bool = True,
                      rotation_tolerance: float = DEFAULT_ROTATION_TOLERANCE, translation_tolerance: float | None = None,
                      max_loop_edges: int | None = None, refine_edges: bool = True, ordered: bool = True,
                      **options) -> MultiwayResult:
    """Register many clouds into cloud 0's frame through a pose graph.

    Args:
        clouds: n >= 2 clouds, each an (N, 3) array of real numbers or a path to a point file
            (any format :func:`gcnet.io.read_points` reads), in acquisition order when there is one.
        method: the pairwise method (as :func:`gcnet.register`).
        edges: "auto" (every pair up to 8 clouds; else the neighbours (i, i+1), (i, i+2) and
            loop-closure candidates where the chained clouds overlap: :mod:`gcnet.multiway.edges`),
            or a list of (i, j) index pairs.
        scheduler: where the pairs run (:func:`gcnet.register_many`'s: None, "local:N", an address).
        min_score: an edge scoring below it is no constraint (also the pairwise ``min_score``).
        optimizer: "gtsam" (the ``multiway`` extra; Cauchy kernel, Levenberg-Marquardt) or
            "open3d" (Open3D's global optimisation with a line process).
        progress: a progress bar over the edges (on stderr).
        rotation_tolerance, translation_tolerance: residuals (degrees; the clouds' unit, None: 4
            voxels) beyond which an edge is switched off after optimisation.
        max_loop_edges: cap on the automatic loop-closure candidates (None: 2n).
        refine_edges: after the first solve, refine each trusted edge by point-to-plane ICP from
            the optimised poses at the clouds' own spacing, add graph-seeded edges between the
            other placed pairs that overlap, and solve again (:mod:`gcnet.multiway.refine`); each
            refined edge keeps its pairwise pose in ``pairwise_pose``, a graph edge says ``graph``.
            Before it, the untrusted edges into clouds left unplaced are candidates that the graph
            may confirm (:mod:`gcnet.multiway.candidates`: two independent edges agreeing, never
            one alone; ``Edge.candidate`` says why). False: neither (no ICP anywhere).
        ordered: the clouds are in acquisition order along one sensor path (a camera carried
            through a room, a car down a street), so the step between consecutive clouds is
            much the same all along it: a placement whose steps to its sequence neighbours are
            unlike the path's typical step (a *jump*: 45 degrees off, or half a step's length)
            loses to one that keeps the path whole, and a block placed with jumps is judged
            again on the whole scene (:mod:`gcnet.multiway.continuity`). False for clouds in no
            particular order, or a path with real jumps (several sweeps, a sensor turned
            quickly between scans).
        **options: :func:`gcnet.register`'s options for every pair (``seed``, ``voxel_size``, ...).
            ``refine`` defaults to True here: a pose graph is only as good as its edges, and the
            point-to-plane polish halves the edges' errors on the synthetic sequences at no
            measurable cost. ``voxel_size="auto"`` (the FPFH methods) is one voxel for every pair
            (:func:`gcnet.multiway.edges.common_voxel_size`), never below the clouds' spacing.

    Returns:
        :class:`~gcnet.multiway.result.MultiwayResult`: ``poses`` (n, 4, 4) float64 ``T_0_i``
        (NaN for a cloud not connected to cloud 0 by trusted edges), ``placed``, the edges used and
        rejected with their scores, residuals and reasons, ``unplaced`` with the reason, timings.
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {optimizer!r}")
    min_score = check_min_score(min_score)
    inputs, arrays = load_clouds(clouds)
    if isinstance(edges, str) and edges != "auto":
        raise ValueError(f"edges must be 'auto' or a list of (i, j) pairs, got {edges!r}")
    pairs = "auto" if isinstance(edges, str) else check_pairs(len(arrays), edges)
    return run_multiway(inputs, arrays, pairs, method=method, scheduler=scheduler, min_score=min_score,
                        optimizer=optimizer, progress=progress, rotation_tolerance=rotation_tolerance,
                        translation_tolerance=translation_tolerance, max_loop_edges=max_loop_edges,
                        options=multiway_options(method, arrays, options), refine_edges=refine_edges,
                        ordered=ordered)


def multiway_options(method: str, arrays, options: dict) -> dict:
    """The pairwise options of a multiway run: ``refine`` on unless given, and for the FPFH
    methods one common voxel for every pair unless one is given (see :func:`register_multiway`)."""
    options = dict(options)
    options.setdefault("refine", True)
    if method in VOXEL_METHODS and options.get("voxel_size", "auto") == "auto":
        options["voxel_size"] = common_voxel_size(arrays)
    return options


def run_multiway(inputs, arrays, pairs, *, method: str, scheduler, min_score: float, optimizer: str, progress: bool,
                 rotation_tolerance: float, translation_tolerance, max_loop_edges, options: dict,
                 known: dict | None = None, on_edge: Callable[[Edge], None] | None = None,
                 refine_edges: bool = True, ordered: bool = True) -> MultiwayResult:
    """The work of :func:`register_multiway` on checked inputs: ``pairs`` "auto" or checked (i, j)
    pairs; ``known`` {(i, j): Edge} already registered (a resumed run: not registered again);
    ``on_edge`` called with each newly registered edge; ``options`` the pairwise options as they
    are (:func:`multiway_options`); ``refine_edges``: the graph-seeded refinement of the trusted
    edges and a second solve (:mod:`.refine`)."""
    n, known = len(arrays), dict(known or {})
    first = sequence_pairs(n) if pairs == "auto" else list(pairs)
    started = time.perf_counter()
    bar, total = _progress(progress), [0]

    def stage(wanted) -> list[Edge]:
        todo = [p for p in wanted if p not in known]
        total[0] += len(wanted)  # the bar counts edges, the ones a resumed run already has included
        bar.update(task, total=total[0], advance=len(wanted) - len(todo))

        def done(edge: Edge) -> None:
            known[(edge.i, edge.j)] = edge
            if on_edge:
                on_edge(edge)
            bar.advance(task)

        register_edges(inputs, arrays, todo, method=method, scheduler=scheduler, optimizer=optimizer,
                       min_score=min_score, on_edge=done, **options)
        return [known[p] for p in wanted]

    with bar:
        task = bar.add_task("multiway", total=0, status="")
        edges = stage(first)
        if pairs == "auto" and n > ALL_PAIRS_UP_TO:
            trusted = [e for e in edges if e.converged and e.score >= min_score and e.information is not None]
            edges += stage(loop_candidates(arrays, chain_poses(n, trusted), first, max_loop_edges))
    seconds = time.perf_counter() - started
    information = sum(e.information_seconds for e in edges)
    timings = {"pairwise": seconds - information, "information": information}
    edges.sort(key=lambda e: (e.i, e.j))
    result = solve_multiway(n, edges, min_score=min_score, optimizer=optimizer, rotation_tolerance=rotation_tolerance,
                            translation_tolerance=translation_tolerance, timings=timings, ordered=ordered)
    if not refine_edges:
        return result
    return refine_and_solve(arrays, edges, result, min_score=min_score, optimizer=optimizer,
                            rotation_tolerance=rotation_tolerance, translation_tolerance=translation_tolerance,
                            timings=timings, num_threads=options.get("num_threads"), ordered=ordered)


def refine_and_solve(arrays, edges, result: MultiwayResult, *, min_score: float, optimizer: str,
                     rotation_tolerance: float, translation_tolerance, timings: dict, num_threads=None,
                     ordered: bool = True) -> MultiwayResult:
    """After the first solve ``result`` of ``edges`` (registered, updated in place): the blocks
    whose trusted edges disagree, or that rest on one edge into cloud 0, judged on the whole
    scene (:mod:`.ambiguity`) and solved again where that changed an edge; the
    candidates (:mod:`.candidates`: untrusted edges into the unplaced clouds that the graph
    confirms), solved again while they place more; then the graph-seeded refinement
    (:mod:`.refine`: the trusted edges refined, graph edges added between the other overlapping
    placed pairs) and the graph solved again on them all. ``timings`` gets "candidates" and
    "refinement"; "optimisation" counts every solve. ``ordered``: as :func:`register_multiway`'s;
    then also, after the candidates, the runs of the sensor's path that still end in a jump are
    judged on the whole scene (:func:`.ambiguity.runs_to_judge`) and solved again where that
    changed an edge."""
    fine = FineClouds(arrays, fine_voxel_size(arrays), num_threads)
    optimisation = result.timings["optimisation"]
    solve = dict(min_score=min_score, optimizer=optimizer, rotation_tolerance=rotation_tolerance,
                 translation_tolerance=translation_tolerance, ordered=ordered)
    started, notes, resolved = time.perf_counter(), {}, 0.0

    def trusted(e: Edge) -> bool:
        return trust_reason(e, min_score) is None

    if judge_blocks(arrays, edges, result.poses, result.placed, fine=fine, trusted=trusted, optimizer=optimizer,
                    tolerance=result.tolerance, ordered=ordered):
        result = solve_multiway(len(arrays), edges, **solve, timings={})
        resolved += result.timings["optimisation"]
    while not result.placed.all():
        confirmed, found = confirm_candidates(arrays, edges, result.poses, fine=fine,
                                              trusted=trusted,
                                              optimizer=optimizer, tolerance=result.tolerance, ordered=ordered)
        notes.update(found)
        if not confirmed:
            break
        placed = int(result.placed.sum())
        result = solve_multiway(len(arrays), edges, **solve, timings={})
        resolved += result.timings["optimisation"]
        if int(result.placed.sum()) <= placed:
            break
    # the sensor's path, last: a run still meeting its neighbours by jumps is judged whole
    runs = runs_to_judge(edges, result.poses, result.placed, result.tolerance[1]) if ordered else []
    if runs and judge_blocks(arrays, edges, result.poses, result.placed, fine=fine, trusted=trusted,
                             optimizer=optimizer, tolerance=result.tolerance, blocks=runs, ordered=ordered,
                             keep_jumps=False):
        result = solve_multiway(len(arrays), edges, **solve, timings={})
        resolved += result.timings["optimisation"]
    optimisation += resolved
    timings = {**timings, "candidates": time.perf_counter() - started - resolved}
    started = time.perf_counter()
    refinement = refine_used_edges(arrays, edges, result.poses, fine_voxel=fine, optimizer=optimizer,
                                   tolerance=result.tolerance)
    added = graph_edges(arrays, edges, result.poses, fine_voxel=fine, optimizer=optimizer, tolerance=result.tolerance)
    timings["refinement"] = time.perf_counter() - started
    result = solve_multiway(len(arrays), list(edges) + added, **solve, timings=timings)
    result.timings["optimisation"] += optimisation
    result.timings["total"] += optimisation
    result.refined, result.graph_edges = refinement["refined"], len(added)
    for k, note in notes.items():
        if k in result.unplaced:
            result.unplaced[k] += f"; {note}"
    return result
