"""One JSON record per evaluated pair, and the JSON-lines file that holds them.

A record is a plain JSON object (non-finite floats become null):

* ``index`` (position in the dataset), ``name`` (``metadata["name"]``, the resume key);
* ``status``: "ok" (the method returned a converged estimate) or "failed" (it raised, the pair
  could not be read, or the estimate is not converged); ``error``: the exception text or the
  method's ``info["reason"]`` (null when ok);
* ``T_est`` / ``T_gt``: 4x4 ``T_target_source`` as nested lists (``T_est`` null when the method
  raised);
* ``rre`` (degrees), ``rte``, ``point_error`` (mean over the source points of
  ``|T_est x - T_gt x|``), ``rmse`` (the gt.info RMSE, 3DMatch pairs only): null without an
  estimate; computed for non-converged estimates too;
* ``rule``: the success criterion of the pair (:data:`RULES`, in words :data:`RULE_TEXT`);
  ``evaluated``: whether the pair counts for it (3DMatch: only |i - j| > 1); ``correct``: the
  estimate is within the rule whether or not the method called it converged (null without an
  estimate), the ground truth the ``converged`` flag is judged against; ``success``: ok,
  evaluated and correct; ``converged`` and ``score`` (the verification's, null if none);
* ``inlier_ratio``: fraction of the method's putative correspondences with
  ``|T_gt x - y| < inlier_threshold`` (null unless the result's info has ``src_corr_points``
  and ``tgt_corr_points``); ``num_correspondences``, ``num_inliers`` (the method's own inlier
  mask), ``fitness``, ``inlier_rmse``, ``num_iterations``;
* ``seconds`` (wall time of the method call; null when the pair could not be read),
  ``timings`` (the method's stages);
* ``info`` (the result's info without the correspondence points) and ``meta`` (the pair's
  metadata), JSON-safe: numpy scalars converted, arrays of up to 64 numbers as lists, larger
  arrays and other objects left out.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..result import RegistrationResult
from ..transforms import apply
from .metrics import inlier_ratio, registration_rmse_sq, transformation_errors

# rule -> (RRE degrees, RTE) thresholds, both strict; "3dmatch-rmse": RMSE <= 0.2 from gt.info.
# "object": RTE in units of the object's radius (the source cloud's bounding sphere about its
# centroid), since object datasets come in any scale (MVP-RG's unit sphere, a 0.15 m bunny).
RULES = {"indoor": (15.0, 0.3), "kitti": (5.0, 2.0), "object": (10.0, 0.1), "3dmatch-rmse": None}
RMSE_THRESHOLD = 0.2
# Each rule in words, for the summary.
RULE_TEXT = {
    "indoor": "RRE < 15 deg and RTE < 0.3 m (3DMatch, pose variant)",
    "kitti": "RRE < 5 deg and RTE < 2 m (KITTI)",
    "object": "RRE < 10 deg and RTE < 10 % of the object's radius (objects)",
    "3dmatch-rmse": "RMSE <= 0.2 m under the gt.info covariance (3DMatch registration recall)",
}
MAX_ARRAY = 64
_DROP = object()


def json_safe(value, max_array: int = MAX_ARRAY):
    """``value`` as JSON-ready Python objects; what cannot be (or is too big) is dropped."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist(), max_array) if value.size <= max_array else _DROP
    if isinstance(value, dict):
        items = ((str(k), json_safe(v, max_array)) for k, v in value.items())
        return {k: v for k, v in items if v is not _DROP}
    if isinstance(value, (list, tuple)):
        items = [json_safe(v, max_array) for v in value]
        return [v for v in items if v is not _DROP]
    return _DROP


def rule_for(metadata: dict) -> str:
    """The success rule of a pair, from its benchmark: 3DMatch RMSE with a gt.info matrix;
    KITTI's for LiDAR kinds (``metadata["kind"]`` "lidar", as ``gcnet synth`` writes, or
    starting with "outdoor"); the object rule for kinds starting with "object"; else indoor."""
    if metadata.get("info") is not None:
        return "3dmatch-rmse"
    kind = str(metadata.get("kind", ""))
    if kind == "lidar" or kind.startswith("outdoor"):
        return "kitti"
    return "object" if kind.startswith("object") else "indoor"


def object_radius(source) -> float:
    """The object rule's length unit: the radius of the source cloud about its centroid."""
    x = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    return float(np.max(np.linalg.norm(x - x.mean(axis=0), axis=1))) if len(x) else float("nan")


def pose_within_rule(rule: str, rre: float, rte: float, rmse: float | None = None, radius: float | None = None) -> bool:
    """Whether a pose with these errors meets ``rule`` (the ground-truth verdict, whatever the
    method said about convergence). ``rmse`` for "3dmatch-rmse", ``radius`` for "object"."""
    if rule == "3dmatch-rmse":
        return rmse is not None and rmse <= RMSE_THRESHOLD
    max_rre, max_rte = RULES[rule]
    if rule == "object":
        max_rte *= radius
    return bool(rre < max_rre and rte < max_rte)


def _rmse(T_est: np.ndarray, T_gt: np.ndarray, metadata: dict) -> float:
    info = np.asarray(metadata["info"], dtype=np.float64)
    if metadata.get("gt_log_inverse"):  # the info matrix belongs to the reverse pair
        T_est, T_gt = np.linalg.inv(T_est), np.linalg.inv(T_gt)
    return math.sqrt(max(registration_rmse_sq(T_est, T_gt, info), 0.0))


def make_record(index: int, outcome, T_gt, metadata: dict, source, seconds: float,
                inlier_threshold: float = 0.10) -> dict:
    """The record of one pair.

    Args:
        index: the pair's position in the dataset.
        outcome: the method's RegistrationResult, or the exception it raised.
        T_gt: (4, 4) float64 ground-truth T_target_source; metadata: the pair's metadata.
        source: (N, 3) source points (source frame), for ``point_error``.
        seconds: wall time of the method call.
        inlier_threshold: distance for the inlier ratio (0.10 m on 3DMatch).
    """
    T_gt = np.asarray(T_gt, dtype=np.float64)
    rule = rule_for(metadata)
    evaluated = True
    if rule == "3dmatch-rmse" and "i" in metadata and "j" in metadata:
        evaluated = abs(int(metadata["i"]) - int(metadata["j"])) > 1
    record = {"index": int(index), "name": str(metadata.get("name", index)), "status": "failed", "error": None, "converged": None,
              "T_est": None, "T_gt": T_gt.tolist(), "rre": None, "rte": None, "point_error": None, "rmse": None,
              "rule": rule, "evaluated": evaluated, "success": False, "correct": None, "score": None,
              "inlier_ratio": None,
              "num_correspondences": 0, "num_inliers": 0, "fitness": None, "inlier_rmse": None,
              "num_iterations": 0, "seconds": float(seconds), "timings": {}, "info": {}, "meta": {}}
    record["meta"] = json_safe(metadata)
    if isinstance(outcome, BaseException):
        record["error"] = f"{type(outcome).__name__}: {outcome}"
        return record
    result: RegistrationResult = outcome
    T = result.transformation
    record.update(T_est=T.tolist(), converged=bool(result.converged), score=result.score, fitness=result.fitness,
                  inlier_rmse=result.inlier_rmse, num_iterations=int(result.num_iterations),
                  num_correspondences=int(len(result.correspondences)),
                  num_inliers=int(np.count_nonzero(result.inlier_mask)), timings=dict(result.timings))
    if np.isfinite(T).all():
        rre, rte = transformation_errors(T, T_gt)
        x = np.asarray(source, dtype=np.float64)
        record.update(rre=rre, rte=rte, point_error=float(np.mean(np.linalg.norm(apply(T - T_gt, x), axis=1))))
        if rule == "3dmatch-rmse":
            record["rmse"] = _rmse(T, T_gt, metadata)
    src_corr, tgt_corr = result.info.get("src_corr_points"), result.info.get("tgt_corr_points")
    if src_corr is not None and tgt_corr is not None:
        record["inlier_ratio"] = inlier_ratio(np.reshape(src_corr, (-1, 3)), np.reshape(tgt_corr, (-1, 3)), T_gt,
                                              inlier_threshold)
    if record["rre"] is not None:
        record["correct"] = pose_within_rule(rule, record["rre"], record["rte"], record["rmse"], object_radius(source))
    if result.converged and record["rre"] is not None:
        record["status"] = "ok"
        record["success"] = bool(evaluated and record["correct"])
    else:
        record["error"] = str(result.info.get("reason") or "the method did not converge")
    record["info"] = json_safe({k: v for k, v in result.info.items() if k not in ("src_corr_points", "tgt_corr_points")})
    return json_safe(record)


def failed_record(index: int, name: str, error: BaseException, T_gt=None, metadata: dict | None = None) -> dict:
    """The record of a pair that could not even be read (no method call, ``seconds`` 0)."""
    record = make_record(index, error, np.eye(4) if T_gt is None else T_gt, dict(metadata or {}, name=name),
                         np.zeros((0, 3)), 0.0)
    record["error"] = f"reading the pair failed: {record['error']}"
    record["seconds"] = None
    if T_gt is None:
        record["T_gt"] = None
    return record


# ------------------------------------------------------------------------------- JSON lines


def append_record(path, record: dict) -> None:
    """Append ``record`` as one JSON line with a single ``os.write`` on an O_APPEND descriptor,
    then fsync: a kill leaves whole lines or a torn last line (which :func:`read_records` drops),
    never a line split around another. The one appender of gcnet eval, gcnet batch and the
    benchmarks' journals."""
    data = (json.dumps(record, allow_nan=False) + "\n").encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        written = os.write(fd, data)
        if written != len(data):  # a short write (disk full): keep the file line-aligned for the reader
            raise OSError(f"{path}: short write ({written} of {len(data)} bytes)")
        os.fsync(fd)
    finally:
        os.close(fd)


def read_records(path, repair: bool = False) -> list[dict]:
    """The records of a JSON-lines file ([] if it does not exist).

    A last line without its newline (a run killed while writing) is ignored, and with
    ``repair=True`` cut off the file so that appending goes on cleanly. A malformed complete
    line raises ValueError naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        return []
    data = path.read_bytes()
    complete = data.rfind(b"\n") + 1
    if repair and complete < len(data):
        with open(path, "r+b") as f:
            f.truncate(complete)
    records = []
    for number, line in enumerate(data[:complete].decode("utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: line {number} is not JSON ({exc})") from None
        if not isinstance(record, dict) or "name" not in record:
            raise ValueError(f"{path}: line {number} is not a pair record")
        records.append(record)
    return records
