"""prepare_pair against the authors' GCNet release: the input batch its data pipeline built for one
3DMatch pair (shared/data/reference-gcnet-3dmatch, made with zhulf0804/GCNet at c010dcf; see its
README.md and reference_inputs.json).

With the paper configurations' ``collate="release"`` our batch is the release's, entry for
entry: the same rows in the same order at every level (level 0 in the fragment's file order, the
coarser levels in the order of KPConv's hash-map subsampling), the same neighbour, pooling and
upsampling lists as ordered lists (ties in the order of KPConv's nanoflann search and std::sort),
and the superpoint normals of Open3D's level-0 normals. ``collate="fast"`` (rows sorted by voxel,
ties broken by index, our own normals) gives the same points (up to the float32 rounding of
barycentres summed in another order) and nearly the same lists: its rows are matched to the
release's by their coordinates (per cloud) and its lists compared as sets of the points they name.
Every expected value is read from the fixture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gcnet import geometry
from gcnet.model.config import get_config
from gcnet.model.inputs import prepare_pair

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FIXTURE = DATA / "reference-gcnet-3dmatch"
PAIR = DATA / "pairs" / "3dmatch-redkitchen-6-0"
LEVELS = 4

# collate="fast": index lists may differ where distance ties at a neighbour limit were broken
# otherwise (the fragment's millimetre lattice makes many equal distances), or at the search
# radius (ours inclusive, the release's strict). Measured: 99.99 % of the level-0 conv entries.
MIN_AGREEMENT = 0.999


@pytest.fixture(scope="module")
def reference():
    files = [FIXTURE / "reference_inputs.npz", PAIR / "source.npy", PAIR / "target.npy"]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        pytest.skip(f"the GCNet reference fixture is not available (missing {', '.join(missing)})")
    with np.load(FIXTURE / "reference_inputs.npz") as npz:
        return {key: npz[key] for key in npz.files}


@pytest.fixture(scope="module")
def pair(reference):
    return np.load(PAIR / "source.npy"), np.load(PAIR / "target.npy")


@pytest.fixture(scope="module")
def release(reference, pair):
    config = get_config("3dmatch")
    assert config.inputs.collate == "release"
    assert config.inputs.neighbor_limits == reference["neighborhood_limits"].tolist()
    return prepare_pair(*pair, config, num_threads=2)


@pytest.fixture(scope="module")
def fast(reference, pair):
    return prepare_pair(*pair, get_config("3dmatch", collate="fast"), num_threads=2)


# ------------------------------------------------------------------ collate="release": the release's batch


def test_release_rows_are_the_references_in_order(reference, release):
    """Every level's points bit for bit, row for row: level 0 is the fragments' file order."""
    for l in range(LEVELS):
        np.testing.assert_array_equal(release["lengths"][l].numpy(), reference[f"stacked_lengths_l{l}"])
        points = release["points"][l].numpy()
        assert points.dtype == np.float32
        same = (points == reference[f"points_l{l}"]).all(axis=1)
        assert same.all(), f"level {l}: {np.count_nonzero(~same)} of {len(same)} rows differ, first {np.argmin(same)}"


# Every level has conv neighbours; pooling and upsampling lists link a level to the next coarser one.
_LISTS = [("neighbors", l) for l in range(LEVELS)] + [(kind, l) for kind in ("pools", "upsamples")
                                                      for l in range(LEVELS - 1)]


@pytest.mark.parametrize("kind,l", _LISTS)
def test_release_lists_are_the_references_entry_for_entry(reference, release, kind, l):
    """Conv neighbours, pooling lists and the nearest coarser point (the one column of the
    upsampling lists the model reads) as ordered lists: 100 % of the entries, ties included."""
    ours = {"neighbors": release["neighbors"], "pools": release["subsampling"], "upsamples": release["upsampling"]}
    got = ours[kind][l].numpy()
    expected = reference[f"{kind}_l{l}"]
    if kind == "upsamples":
        assert got.shape == (len(expected), 1)
        expected = expected[:, :1]
    assert got.dtype == expected.dtype == np.int64
    assert got.shape == expected.shape
    rows = (got == expected).all(axis=1)
    assert rows.all(), (f"level {l} {kind}: {np.count_nonzero(~rows)} rows differ, e.g. row {np.argmin(rows)}: "
                        f"{got[np.argmin(rows)].tolist()} vs {expected[np.argmin(rows)].tolist()}")


def test_release_superpoint_normals_are_the_references(reference, release):
    """Open3D's level-0 normals, nested plain means over the release's voxels: within float32
    rounding of the release's own averaging (1.2e-7 measured)."""
    got = release["normals"].numpy()
    expected = reference[f"normals_l{LEVELS - 1}"]
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


def test_release_batch_is_the_same_at_one_thread(pair, release):
    one = prepare_pair(*pair, get_config("3dmatch"), num_threads=1)
    for key in ("points", "lengths", "neighbors", "subsampling", "upsampling"):
        for a, b in zip(one[key], release[key]):
            assert a.shape == b.shape and bool((a == b).all()), key
    assert bool((one["normals"] == release["normals"]).all())


# ------------------------------------------------------------------ collate="fast": the same sets


@pytest.fixture(scope="module")
def row_maps(reference, fast):
    """Per level, (N_l,) int64: the reference row holding each of our rows' point (nearest in the
    same cloud), and the largest distance between matched points."""
    maps = []
    for l in range(LEVELS):
        points = fast["points"][l].numpy().astype(np.float64)
        theirs = reference[f"points_l{l}"].astype(np.float64)
        ours_len = fast["lengths"][l].numpy()
        ref_len = reference[f"stacked_lengths_l{l}"].astype(np.int64)
        if not np.array_equal(ours_len, ref_len):
            maps.append(None)
            continue
        rows, worst = np.empty(len(points), dtype=np.int64), 0.0
        for start, stop in ((0, ours_len[0]), (ours_len[0], ours_len.sum())):
            distance, nearest = cKDTree(theirs[start:stop]).query(points[start:stop])
            rows[start:stop] = nearest + start
            worst = max(worst, float(distance.max()))
        maps.append((rows, worst))
    return maps


def level_map(row_maps, l):
    if row_maps[l] is None:
        pytest.fail(f"level {l} has other sizes than the reference: no rows to compare")
    return row_maps[l][0]


def set_agreement(ours, theirs, query_rows, support_rows):
    """(fraction of rows whose sets are equal, fraction of entries shared) of index lists ``ours``
    (N, K) and ``theirs`` (N_ref, K'), each padded with its support count. Row i of ours is row
    query_rows[i] of theirs; our support j is their support support_rows[j]."""
    n_support = len(support_rows)
    real = ours < n_support
    mapped = np.where(real, support_rows[np.minimum(ours, n_support - 1)], -1)
    other = theirs[query_rows]
    other_real = other < n_support
    row = np.arange(len(ours))[:, None]
    ours_keys = (row * n_support + mapped)[real]
    their_keys = (row * n_support + other)[other_real]
    shared_keys = np.intersect1d(ours_keys, their_keys, assume_unique=True)
    shared = np.bincount(shared_keys // n_support, minlength=len(ours))
    ours_count, their_count = real.sum(axis=1), other_real.sum(axis=1)
    equal_rows = (shared == ours_count) & (shared == their_count)
    return float(equal_rows.mean()), float(shared.sum() / np.maximum(ours_count, their_count).sum())


def test_level_sizes_are_the_references(reference, fast):
    got = [fast["lengths"][l].tolist() for l in range(LEVELS)]
    expected = [reference[f"stacked_lengths_l{l}"].tolist() for l in range(LEVELS)]
    assert got == expected


def test_points_are_the_references(reference, fast, row_maps):
    for l in range(LEVELS):
        rows = level_map(row_maps, l)
        assert len(np.unique(rows)) == len(rows), f"level {l}: two of our points match one of the reference's"
        assert row_maps[l][1] <= 1e-6, f"level {l}: points differ by up to {row_maps[l][1]:.3g} m"


@pytest.mark.parametrize("l", range(LEVELS))
def test_conv_neighbours_agree(reference, fast, row_maps, l):
    rows = level_map(row_maps, l)
    neighbours = fast["neighbors"][l].numpy()
    assert neighbours.shape[1] == reference[f"neighbors_l{l}"].shape[1]
    _, entries = set_agreement(neighbours, reference[f"neighbors_l{l}"], rows, rows)
    assert entries >= MIN_AGREEMENT, f"level {l}: {entries:.5f} of the neighbour entries agree"


@pytest.mark.parametrize("l", range(LEVELS - 1))
def test_pooling_lists_agree(reference, fast, row_maps, l):
    fine, coarse = level_map(row_maps, l), level_map(row_maps, l + 1)
    _, entries = set_agreement(fast["subsampling"][l].numpy(), reference[f"pools_l{l}"], coarse, fine)
    assert entries >= MIN_AGREEMENT, f"level {l}: {entries:.5f} of the pooling entries agree"


@pytest.mark.parametrize("l", range(LEVELS - 1))
def test_nearest_upsampling_agrees(reference, fast, row_maps, l):
    """The model reads column 0 only: each point's nearest coarser point."""
    fine, coarse = level_map(row_maps, l), level_map(row_maps, l + 1)
    up = fast["upsampling"][l].numpy()[:, 0]
    theirs = reference[f"upsamples_l{l}"][fine, 0]
    n = len(coarse)
    mapped = np.where(up < n, coarse[np.minimum(up, n - 1)], n)
    agreement = float((mapped == theirs).mean())
    assert agreement >= MIN_AGREEMENT, f"level {l}: {agreement:.5f} of the nearest coarse points agree"


def test_superpoint_normals_are_the_references_nested_means(reference, fast, row_maps):
    """Ours come from our own level-0 normals, the reference's from Open3D 0.20's: they agree on
    nearly every superpoint; a handful differ where a degenerate neighbourhood's level-0 normal
    flipped or turned."""
    rows = level_map(row_maps, LEVELS - 1)
    got = fast["normals"].numpy().astype(np.float64)
    expected = reference[f"normals_l{LEVELS - 1}"].astype(np.float64)[rows]
    assert got.shape == expected.shape
    got_norm, expected_norm = np.linalg.norm(got, axis=1), np.linalg.norm(expected, axis=1)
    # unnormalised means: superpoints on curved or cluttered parts are visibly shorter than 1
    assert np.median(np.abs(got_norm - expected_norm)) < 1e-5
    assert np.percentile(np.abs(got_norm - expected_norm), 99) < 0.05
    cos = np.clip((got * expected).sum(axis=1) / (got_norm * expected_norm), -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    assert np.median(angle) < 0.01
    assert np.percentile(angle, 99) < 5.0
    assert (np.linalg.norm(got - expected, axis=1) > 0.05).mean() < 0.02


def test_reference_level0_normals_average_to_its_superpoint_normals(reference, fast, row_maps):
    """The reference's own level-0 normals, averaged through our pyramid's voxels (parents) level
    by level, give its superpoint normals: the same cells, the same nested plain means."""
    rows0, rows_c = level_map(row_maps, 0), level_map(row_maps, LEVELS - 1)
    config = get_config("3dmatch")
    pyramid = geometry.kpconv_pyramid(fast["points"][0].numpy(), fast["lengths"][0].numpy(), config.inputs.first_voxel,
                                      LEVELS, config.inputs.conv_radius, config.inputs.neighbor_limits)
    np.testing.assert_array_equal(pyramid.points[-1], fast["points"][-1].numpy())  # the batch's rows
    normals = reference["normals_l0"].astype(np.float64)[rows0]
    for l in range(LEVELS - 1):
        parents, m = pyramid.parents[l], len(pyramid.points[l + 1])
        sums = np.stack([np.bincount(parents, weights=normals[:, c], minlength=m) for c in range(3)], axis=1)
        normals = sums / np.bincount(parents, minlength=m)[:, None]
    expected = reference[f"normals_l{LEVELS - 1}"].astype(np.float64)[rows_c]
    np.testing.assert_allclose(normals, expected, rtol=0, atol=1e-5)
