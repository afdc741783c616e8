"""Evidence against a pose: what a wrong pose cannot fake, and support that any pose would have.

The verification (:mod:`gcnet.verification`) asks whether the surfaces coincide at a pose. That
question has two blind spots, which the measurements here cover:

* **Free space.** A depth camera or a LiDAR sees along rays: the space between the sensor and
  each point it saw is empty. At a right pose, the other cloud's points never sit in that
  space (they lie on the seen surfaces, or behind them, where the sensor could not see). A
  room turned by 90 degrees fits its walls, but its furniture and its far walls land in the
  middle of the room the other scan saw empty. :func:`free_space_violation` counts them. It
  takes each cloud's frame origin for its sensor (scans come in their sensor's frame:
  3DMatch fragments in their first camera's, KITTI scans in the LiDAR's, gcnet's synthetic
  pairs likewise), unless the origin lies far off the cloud (``sensor_viewpoint``).
* **Chance support.** Support that every pose has counts for nothing: in a dense volume (or
  with an inlier threshold above the point spacing) every pose "coincides".
  :func:`chance_coincidence` measures the surfaces' coincidence at poses that cannot be right
  (this pose turned 40 degrees about random axes through the overlap), the level a pose's own
  coincidence must rise above.
* **Handedness and scale.** No rigid pose aligns a cloud with its mirror image, nor with a copy
  at another scale; the best rigid pose still finds some inliers. :func:`handedness_and_scale`
  fits the correspondences once with the source mirrored, and once at the scale their pairwise
  distances suggest; a fit that explains far more of them than the rigid pose says what is
  wrong with the input.

All functions take float64 arrays in the frames named in their docstrings and use the native
kernels (gcnet.geometry, gcnet.estimation) on small samples: a few milliseconds each.
"""

from __future__ import annotations

import math

import numpy as np

from . import transforms

# Queries the free-space test samples, and how near a reference ray must pass a query point
# (in inlier thresholds, at the query's depth) to count as having looked through it. At 10-30 %
# overlap only a few dozen of 300 samples were observed, and 2-3 violations more or less turned
# verdicts (design seed 16180, indoor 10-30 %: with 1,000 samples 2 more wrong poses flagged and
# 2 more right ones kept of 25 pairs); 1,000 cost 4-5 ms more per 3DMatch pair.
FREE_SPACE_SAMPLES = 1000
RAY_LATERAL = 0.5
# A ray that ends this many thresholds beyond a query point looked through it. Several, because
# a ray grazing a wall ends a little beyond a point on that wall.
RAY_MARGIN = 3.0
# A query point within this many thresholds of the reference lies on its surface: no violation.
ON_SURFACE = 2.0
RAY_CANDIDATES = 8
# Fewer observed queries than this say nothing about free space.
MIN_OBSERVED = 20
# The widest a passing ray may be (a chord on the unit sphere of directions); see RAY_LATERAL.
MAX_RAY_CHORD = 0.05

# Poses that cannot be right: this many turns of CHANCE_TURN_DEG about random axes.
CHANCE_TURNS = 4
CHANCE_TURN_DEG = 40.0
CHANCE_SAMPLES = 400

# Handedness and scale: RANSAC draws of each alternative fit, and how much more it must explain.
ALTERNATIVE_FIT_ITERATIONS = 1000
EXPLAINS_MORE = 1.5  # the alternative's inliers over the rigid pose's
MIN_EXTRA_INLIERS = 10
MIN_SCALE_CHANGE = 1.1  # scales within 10 % of 1 are no scale change
SCALE_PAIRS = 20000
SCALE_MIN_DISTANCE = 20.0  # in thresholds: pairs nearer than this measure the ratio too coarsely
SCALE_BIN = 0.04  # in ln(ratio)
MAX_LOG_SCALE = math.log(4.0)

# The frame origin is taken for the sensor when it lies within this many bounding-box diagonals
# of the cloud (as gcnet.methods.fpfh.SENSOR_ORIGIN_REACH): farther, it is a map's origin.
SENSOR_REACH = 1.0
# The verification's searches run on the process's thread count (gcnet.set_num_threads), as the
# rest of the registration: on the idle 2-core AMD EPYC that cuts a 3DMatch pair's verification
# from 56-64 to 42-44 ms (median of 15 registrations, issue 25). On a machine busy with other
# processes a second thread can cost more than it saves (OpenMP's spin-wait, GOMP_SPINCOUNT,
# which import gcnet sets): there, gcnet.set_num_threads(1). The hits are the same at any count.
SEARCH_THREADS = None


def nearest_within(queries: np.ndarray, supports: np.ndarray, radius: float) -> np.ndarray:
    """(N,) float64: each query's distance to its nearest support, +inf where none lies within
    ``radius``. The screens here only ask "within a few thresholds?", and a k-d tree's nearest
    search of a query far off the cloud (a turned pose's points) visits most of its leaves: the
    radius-capped search stops at the radius. The distance is recomputed in float64 from the
    support the (float32) search found."""
    from . import geometry

    if len(queries) == 0 or len(supports) == 0:
        return np.full(len(queries), np.inf)
    index = geometry.radius_neighbors(queries, supports, radius, max_neighbors=1,
                                      num_threads=SEARCH_THREADS)[:, 0]
    found = index < len(supports)
    distances = np.full(len(queries), np.inf)
    distances[found] = np.linalg.norm(queries[found] - supports[index[found]], axis=1)
    return distances

def sensor_viewpoint(points: np.ndarray) -> np.ndarray | None:
    """The sensor position of a cloud in its own frame ((3,) float64): the frame's origin, or
    None where the origin lies more than SENSOR_REACH bounding-box diagonals off the cloud."""
    if len(points) == 0:
        return None
    low, high = points.min(axis=0), points.max(axis=0)
    outside = np.linalg.norm(np.maximum(0.0, np.maximum(low, -high)))
    return np.zeros(3) if outside <= SENSOR_REACH * np.linalg.norm(high - low) else None


def free_space_violation(queries: np.ndarray, reference: np.ndarray, viewpoint, threshold: float,
                         rng: np.random.Generator) -> tuple[int, int]:
    """How many of ``queries`` lie in space the reference's sensor saw empty.

    Args:
        queries: (Q, 3) points moved into the reference's frame (the other cloud at the pose).
        reference: (M, 3) the reference cloud in its frame; viewpoint: (3,) its sensor there.
        threshold: the inlier distance. rng: picks at most FREE_SPACE_SAMPLES queries.

    Returns:
        ``(violating, observed)``: observed queries have a reference ray passing within
        RAY_LATERAL thresholds of them; violating ones are off the reference's surface (more than
        ON_SURFACE thresholds from its nearest point: the nearest point, not the passing rays'
        ends, which scatter at grazing incidence) with such a ray ending more than RAY_MARGIN
        thresholds beyond them.
    """
    return free_space_counts([_sample(queries, rng)], reference, viewpoint, threshold)[0]


def _sample(queries: np.ndarray, rng) -> np.ndarray:
    if len(queries) > FREE_SPACE_SAMPLES:
        return queries[rng.choice(len(queries), FREE_SPACE_SAMPLES, replace=False)]
    return queries


def free_space_counts(query_sets: list, reference: np.ndarray, viewpoint, threshold: float) -> list:
    """``(violating, observed)`` of each set of queries (see :func:`free_space_violation`),
    searched together: the reference's trees are built once. ``query_sets``: (Q_i, 3) float64
    arrays in the reference's frame, each used whole (sample them first); ``reference`` (M, 3)
    in its frame, ``viewpoint`` (3,) its sensor there."""
    from . import geometry

    empty = [(0, 0)] * len(query_sets)
    if len(reference) == 0:
        return empty
    ref = reference - viewpoint
    ref_depth = np.linalg.norm(ref, axis=1)
    keep = ref_depth > 0
    ref, ref_depth = ref[keep], ref_depth[keep]
    if len(ref) == 0:
        return empty
    kept = []
    for queries in query_sets:
        q = queries - viewpoint
        depth = np.linalg.norm(q, axis=1)
        use = depth > threshold  # a point at the sensor has no ray
        kept.append((queries[use], q[use], depth[use]))
    sizes = [len(item[0]) for item in kept]
    if sum(sizes) == 0:
        return empty
    queries, q, depth = (np.concatenate([item[i] for item in kept]) for i in range(3))
    # Rays as points on the unit sphere: the nearest directions are the rays passing nearest.
    # The search stops at the widest chord a passing ray may have (a kNN search of a direction
    # no ray takes visits most of the tree); what it leaves out could not pass.
    index, chord = geometry.radius_neighbors(q / depth[:, None], ref / ref_depth[:, None], MAX_RAY_CHORD,
                                             max_neighbors=min(RAY_CANDIDATES, len(ref)), return_distances=True,
                                             num_threads=SEARCH_THREADS)
    passing = chord < np.minimum(RAY_LATERAL * threshold / depth, MAX_RAY_CHORD)[:, None]
    index = np.where(passing, index, 0)  # padded slots (index len(ref)) do not pass
    beyond = passing & (ref_depth[index] > depth[:, None] + RAY_MARGIN * threshold)
    nearest = nearest_within(queries, reference, ON_SURFACE * threshold)
    violating = beyond.any(axis=1) & (nearest > ON_SURFACE * threshold)
    observed = passing.any(axis=1)
    bounds = np.cumsum([0] + sizes)
    return [(int(np.count_nonzero(violating[a:b])), int(np.count_nonzero(observed[a:b])))
            for a, b in zip(bounds[:-1], bounds[1:])]


def poses_free_space(src: np.ndarray, tgt: np.ndarray, poses: list, threshold: float, rngs: list,
                     viewpoints=(None, None)) -> list:
    """For each pose (T_target_source) the larger of the two clouds' free-space violation
    fractions: the source moved into the target's seen-empty space, and the target moved back
    into the source's. ``rngs``: one generator per pose, drawing its samples (the source's, then
    the target's). ``viewpoints``: (source's, target's sensor, each (3,) in its own frame, or
    None: :func:`sensor_viewpoint`). None for a pose where neither side observes MIN_OBSERVED
    points or no sensor is known."""
    fractions = [[] for _ in poses]
    sides = ((src, tgt, viewpoints[1], lambda T: T), (tgt, src, viewpoints[0], transforms.invert))
    for moving, reference, viewpoint, pose_of in sides:
        viewpoint = sensor_viewpoint(reference) if viewpoint is None else np.asarray(viewpoint, np.float64)
        if viewpoint is None:
            continue
        sets = [_sample(transforms.apply(pose_of(T), moving), rng) for T, rng in zip(poses, rngs)]
        for mine, (violating, observed) in zip(fractions, free_space_counts(sets, reference, viewpoint, threshold)):
            if observed >= MIN_OBSERVED:
                mine.append(violating / observed)
    return [max(f) if f else None for f in fractions]


def turn_about(axis: np.ndarray, degrees: float, centre: np.ndarray) -> np.ndarray:
    """4x4 rotation by ``degrees`` about the unit ``axis`` through ``centre`` (Rodrigues)."""
    R = transforms.axis_angle(axis, math.radians(degrees))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre - R @ centre
    return T


def chance_coincidence(src: np.ndarray, tgt: np.ndarray, T: np.ndarray, centre: np.ndarray, threshold: float,
                       rng: np.random.Generator, coincidence, coincidence_radius: float) -> float:
    """The mean surface coincidence (``coincidence(distances)``) of a sample of the source at
    CHANCE_TURNS poses that cannot be right: ``T`` turned CHANCE_TURN_DEG about random axes
    through ``centre`` (target frame). Near a pose's own coincidence, its support is what any
    pose gets (a dense volume, a threshold above the point spacing). ``coincidence_radius``:
    the farthest distance ``coincidence`` looks at (farther ones count as +inf)."""
    sample = src if len(src) <= CHANCE_SAMPLES else src[rng.choice(len(src), CHANCE_SAMPLES, replace=False)]
    moved = np.concatenate([transforms.apply(turn_about(rng.normal(size=3), CHANCE_TURN_DEG, centre) @ T, sample)
                            for _ in range(CHANCE_TURNS)])
    # one search for all the turns; coincidence looks no farther than its radius
    distances = nearest_within(moved, tgt, coincidence_radius)
    return float(np.mean([coincidence(d) for d in np.split(distances, CHANCE_TURNS)]))


def _ransac_inliers(sc: np.ndarray, tc: np.ndarray, threshold: float, seed: int) -> int:
    from . import estimation

    if len(sc) < 3:
        return 0
    pairs = np.stack([np.arange(len(sc))] * 2, axis=1)
    fit = estimation.ransac(sc, tc, pairs, threshold, max_iterations=ALTERNATIVE_FIT_ITERATIONS, seed=seed,
                            num_threads=SEARCH_THREADS)
    return int(fit.num_inliers) if fit.converged else 0


def _distance_ratio_scale(sc: np.ndarray, tc: np.ndarray, threshold: float, rng) -> float:
    """The source-to-target scale the correspondences' pairwise distances agree on most
    (|t_i - t_j| / |s_i - s_j|, the mode of its log), 1 when nothing stands out."""
    n = len(sc)
    if n < 4:
        return 1.0
    i, j = rng.integers(0, n, SCALE_PAIRS), rng.integers(0, n, SCALE_PAIRS)
    ds = np.linalg.norm(sc[i] - sc[j], axis=1)
    dt = np.linalg.norm(tc[i] - tc[j], axis=1)
    use = (ds > SCALE_MIN_DISTANCE * threshold) & (dt > SCALE_MIN_DISTANCE * threshold)
    if np.count_nonzero(use) < 20:
        return 1.0
    log_ratio = np.log(dt[use] / ds[use])
    bins = np.arange(-MAX_LOG_SCALE, MAX_LOG_SCALE + SCALE_BIN, SCALE_BIN)
    counts, edges = np.histogram(log_ratio, bins=bins)
    smooth = np.convolve(counts, np.ones(3), mode="same")
    peak = int(np.argmax(smooth))
    return float(math.exp(0.5 * (edges[peak] + edges[peak + 1])))


def handedness_and_scale(sc: np.ndarray, tc: np.ndarray, rigid_inliers: int, threshold: float,
                         seed: int = 0) -> dict:
    """Whether the correspondences fit a reflection or a scale change far better than a pose.

    Args:
        sc, tc: (K, 3) corresponding points, source frame / target frame (float64).
        rigid_inliers: the correspondences the rigid pose explains (0 and more).
        threshold: the inlier distance; seed: the fits' RANSAC seed.

    Returns:
        dict with ``mirrored_inliers`` (RANSAC's best rigid fit with the source mirrored),
        ``scale`` (the source's size over the target's the pairwise distances suggest),
        ``scaled_inliers`` (the best fit with the source rescaled by it; 0 when the scale is
        within MIN_SCALE_CHANGE of 1), and the verdicts ``mirrored`` and ``scaled``: the
        alternative explains EXPLAINS_MORE times the rigid pose's inliers and MIN_EXTRA_INLIERS
        more.
    """
    rng = np.random.default_rng(seed)
    mirror = np.array([-1.0, 1.0, 1.0])
    mirrored_inliers = _ransac_inliers(sc * mirror, tc, threshold, seed)
    target_over_source = _distance_ratio_scale(sc, tc, threshold, rng)
    scaled_inliers = 0
    if max(target_over_source, 1 / target_over_source) >= MIN_SCALE_CHANGE:
        scaled_inliers = _ransac_inliers(sc * target_over_source, tc, threshold, seed)

    def explains_more(k: int) -> bool:
        return k >= EXPLAINS_MORE * rigid_inliers and k >= rigid_inliers + MIN_EXTRA_INLIERS

    return {"mirrored_inliers": mirrored_inliers, "mirrored": explains_more(mirrored_inliers),
            "scale": 1.0 / target_over_source, "scaled_inliers": scaled_inliers,
            "scaled": scaled_inliers > 0 and explains_more(scaled_inliers)}
