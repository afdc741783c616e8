"""PairFolder, write_pair and measure_overlap: a folder of pairs in shared/data's layout (the real
one where ../shared/data is, a synthetic one everywhere), round trips, errors, and overlaps
checked against scipy's cKDTree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from gcnet.data import PairFolder, measure_overlap, read_pair, write_pair


def scipy_overlap(source, target, T, radius) -> float:
    moved = np.asarray(source, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    distances, _ = cKDTree(np.asarray(target, dtype=np.float64)).query(moved)
    return float(np.mean(distances <= radius))


def rigid(rng, translation_scale=1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-translation_scale, translation_scale, 3)
    return T


@pytest.fixture
def pair_arrays(rng):
    source = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    target = rng.uniform(-1, 1, (400, 3)).astype(np.float32)
    return source, target, rigid(rng), {"kind": "test", "overlap": np.float64(0.25), "counts": np.arange(3)}


# ------------------------------------------------------------------- a folder of pairs, as shared
# conftest's `pair_folder`: ../shared/data/pairs where it is, and everywhere a folder in its
# layout written with numpy (tests/synthetic_sources.py) whose meta.json overlaps are scipy's.


@pytest.fixture(scope="session")
def shared_pairs(pair_folder):
    root, truth = pair_folder
    return PairFolder(root), truth


def test_shared_pairs_load(shared_pairs):
    pairs, truth = shared_pairs
    folders = sorted(p.name for p in pairs.root.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(pairs) == len(folders) and pairs.names == folders
    for (source, target, T, meta), name in zip(pairs, folders):
        assert meta["name"] == name
        assert source.dtype == np.float32 and source.shape == (meta["source_points"], 3)
        assert target.dtype == np.float32 and target.shape == (meta["target_points"], 3)
        assert T.shape == (4, 4) and T.dtype == np.float64
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-3)
        if truth is not None:  # what was written
            source_w, target_w, T_w, meta_w = truth.pairs[name]
            np.testing.assert_array_equal(source, source_w)
            np.testing.assert_array_equal(target, target_w)
            np.testing.assert_array_equal(T, T_w)
            assert {k: meta[k] for k in meta_w} == meta_w
    if truth is not None:
        assert folders == sorted(truth.pairs)


def test_shared_pairs_overlap_reproduced(shared_pairs):
    pairs, _ = shared_pairs
    for source, target, T, meta in pairs:
        radius = meta["overlap_at"]
        after = measure_overlap(source, target, T, radius)
        identity = measure_overlap(source, target, np.eye(4), radius)
        assert after == pytest.approx(meta["overlap_after_gt"], abs=0.01), meta["name"]
        assert identity == pytest.approx(meta["overlap_at_identity"], abs=0.01), meta["name"]


def test_shared_pair_by_name_and_negative_index(shared_pairs):
    pairs, _ = shared_pairs
    name = pairs.names[-1]
    by_name, by_index = pairs[name], pairs[-1]
    assert by_name.metadata["name"] == name == by_index.metadata["name"]
    np.testing.assert_array_equal(by_name.source, by_index.source)


# --------------------------------------------------------------------------- write / read back


def test_write_pair_round_trip_is_exact(tmp_path, pair_arrays):
    source, target, T, meta = pair_arrays
    write_pair(tmp_path / "b", source, target, T, meta)
    write_pair(tmp_path / "a", source[:10].astype(np.float64), target[:20], np.eye(4), {})
    ds = PairFolder(tmp_path)
    assert ds.names == ["a", "b"] and len(ds) == 2
    s, t, T_read, m = ds[1]
    assert s.dtype == np.float32 and t.dtype == np.float32
    np.testing.assert_array_equal(s, source)
    np.testing.assert_array_equal(t, target)
    np.testing.assert_array_equal(T_read, T)  # the pose text round-trips float64 exactly
    assert m == {"kind": "test", "overlap": 0.25, "counts": [0, 1, 2], "name": "b"}
    first = ds["a"]
    assert first.source.dtype == np.float32 and len(first.source) == 10
    assert [p.metadata["name"] for p in ds] == ["a", "b"]


def test_write_pair_rejects_bad_input(tmp_path, pair_arrays):
    source, target, T, meta = pair_arrays
    with pytest.raises(ValueError, match="source"):
        write_pair(tmp_path / "p", source[:, :2], target, T, meta)
    with pytest.raises(ValueError, match="target"):
        write_pair(tmp_path / "p", source, np.full((3, 3), np.nan), T, meta)
    with pytest.raises(ValueError, match="T_target_source"):
        write_pair(tmp_path / "p", source, target, 2 * T, meta)
    with pytest.raises(TypeError, match="meta"):
        write_pair(tmp_path / "p", source, target, T, {"x": object()})
    assert not (tmp_path / "p").exists()  # nothing half-written


# ---------------------------------------------------------------------------------- errors


def test_missing_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        PairFolder(tmp_path / "nowhere")


def test_root_is_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(NotADirectoryError):
        PairFolder(tmp_path / "f")


def test_empty_root(tmp_path):
    (tmp_path / ".hidden").mkdir()
    with pytest.raises(FileNotFoundError, match="no pair folders"):
        PairFolder(tmp_path)


@pytest.mark.parametrize("missing", ["source.npy", "target.npy", "T_target_source.txt"])
def test_folder_missing_a_file(tmp_path, pair_arrays, missing):
    folder = write_pair(tmp_path / "pair-0", *pair_arrays)
    (folder / missing).unlink()
    with pytest.raises(FileNotFoundError, match=f"pair-0.*{missing}"):
        PairFolder(tmp_path)


@pytest.mark.parametrize(
    "text",
    [
        "1 0 0\n0 1 0\n0 0 1\n",
        "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n0 0 0 1\n",
        "1 0 0 0\n0 1 0 0\n0 0 x 0\n0 0 0 1\n",
        "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
        "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n",
        "1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n",
        "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
        "",
    ],
)
def test_malformed_matrix(tmp_path, pair_arrays, text):
    folder = write_pair(tmp_path / "pair-0", *pair_arrays)
    (folder / "T_target_source.txt").write_text(text)
    ds = PairFolder(tmp_path)  # the files exist: the error comes when the pair is read
    with pytest.raises(ValueError, match="T_target_source.txt"):
        ds[0]


def test_bad_points_file(tmp_path, pair_arrays):
    folder = write_pair(tmp_path / "pair-0", *pair_arrays)
    np.save(folder / "target.npy", np.zeros((5, 2), np.float32))
    with pytest.raises(ValueError, match="target.npy"):
        PairFolder(tmp_path)[0]
    np.save(folder / "target.npy", np.zeros((5, 3), np.bool_))
    with pytest.raises(TypeError, match="target.npy"):
        PairFolder(tmp_path)[0]
    huge = np.zeros((5, 3), np.int64)
    huge[2, 1] = 2**53 + 1
    np.save(folder / "target.npy", huge)
    with pytest.raises(ValueError, match="target.npy"):
        PairFolder(tmp_path)[0]
    np.save(folder / "target.npy", np.array([{"points": 1}], dtype=object))
    with pytest.raises(ValueError, match="target.npy"):
        PairFolder(tmp_path)[0]


@pytest.mark.parametrize("dtype", [np.int16, np.int64, np.uint32, np.float16])
def test_an_integer_or_float16_points_file_is_read_exactly(tmp_path, pair_arrays, dtype):
    folder = write_pair(tmp_path / "pair-0", *pair_arrays)
    values = (pair_arrays[1] * 1000 + 1000).astype(dtype)  # non-negative for the unsigned type
    np.save(folder / "target.npy", values)
    target = PairFolder(tmp_path)[0].target
    oracle = values.astype(np.float32 if dtype == np.float16 else np.float64)  # exact either way
    assert target.dtype == oracle.dtype
    np.testing.assert_array_equal(target, oracle)


@pytest.mark.parametrize("text", ["[1, 2]", "{not json"])
def test_bad_meta(tmp_path, pair_arrays, text):
    folder = write_pair(tmp_path / "pair-0", *pair_arrays)
    (folder / "meta.json").write_text(text)
    with pytest.raises(ValueError, match="meta.json"):
        read_pair(folder)


def test_bad_index(tmp_path, pair_arrays):
    write_pair(tmp_path / "pair-0", *pair_arrays)
    ds = PairFolder(tmp_path)
    with pytest.raises(IndexError):
        ds[1]
    with pytest.raises(IndexError):
        ds[-2]
    with pytest.raises(KeyError, match="pair-1"):
        ds["pair-1"]
    with pytest.raises(TypeError):
        ds[0.0]
    assert "1 pairs" in repr(ds)


# ----------------------------------------------------------------------------- measure_overlap


def test_overlap_closed_form(rng):
    target = rng.uniform(-1, 1, (2000, 3))
    T = rigid(rng)
    source = (target - T[:3, 3]) @ T[:3, :3]  # exactly the target, expressed in another frame
    assert measure_overlap(source, target, T, 1e-3) == 1.0
    far = source + np.array([0.0, 0.0, 100.0]) @ T[:3, :3]  # half the source 100 m away
    mixed = np.concatenate([source[:1000], far[1000:]])
    assert measure_overlap(mixed, target, T, 1e-3) == 0.5
    assert measure_overlap(target + 50.0, target, np.eye(4), 0.1) == 0.0


def test_overlap_matches_scipy(rng):
    for _ in range(5):
        source = rng.normal(size=(3000, 3)).astype(np.float32)
        target = rng.normal(size=(2500, 3)).astype(np.float32)
        T = rigid(rng, 0.2)
        radius = float(rng.uniform(0.02, 0.3))
        assert measure_overlap(source, target, T, radius) == pytest.approx(scipy_overlap(source, target, T, radius), abs=1e-3)


def test_overlap_errors(rng):
    cloud = rng.normal(size=(10, 3))
    with pytest.raises(ValueError, match="source"):
        measure_overlap(np.zeros((0, 3)), cloud, np.eye(4), 0.1)
    with pytest.raises(ValueError, match="target"):
        measure_overlap(cloud, np.zeros((0, 3)), np.eye(4), 0.1)
    with pytest.raises(ValueError, match="T_target_source"):
        measure_overlap(cloud, cloud, np.eye(3), 0.1)
    with pytest.raises(ValueError, match="radius"):
        measure_overlap(cloud, cloud, np.eye(4), 0.0)
    with pytest.raises(TypeError, match="source"):
        measure_overlap(cloud > 0, cloud, np.eye(4), 0.1)
    grid = np.round(cloud * 4)  # integer coordinates are their values as float64
    other = np.round(rng.normal(size=(10, 3)) * 4)
    assert measure_overlap(grid.astype(np.int32), other.tolist(), np.eye(4), 1.5) \
        == measure_overlap(grid, other, np.eye(4), 1.5)



def test_a_pair_folder_of_ply_clouds_without_meta_json_is_read(tmp_path, pair_arrays):
    """The layout a user makes by hand (issue 26): any readable point format, meta.json optional."""
    from gcnet import io

    source, target, T = pair_arrays[:3]
    folder = tmp_path / "mine"
    folder.mkdir()
    io.write_points(folder / "source.ply", source)
    (folder / "target.xyz").write_text("".join(f"{x!r},{y!r},{z!r}\n" for x, y, z in np.asarray(target, float).tolist()))
    io.write_pose(folder / "T_target_source.txt", T)
    pair = PairFolder(tmp_path)[0]
    np.testing.assert_array_equal(pair.source, source)
    np.testing.assert_array_equal(pair.target, np.asarray(target, float))
    np.testing.assert_array_equal(pair.T_target_source, T)
    assert pair.metadata == {"name": "mine"}


def test_two_files_for_one_cloud_are_refused(tmp_path, pair_arrays):
    from gcnet import io

    folder = write_pair(tmp_path / "pair-0", *pair_arrays)
    io.write_points(folder / "source.ply", pair_arrays[0])
    with pytest.raises(ValueError, match=r"source\.ply, source\.npy: keep one file per cloud"):
        PairFolder(tmp_path)
