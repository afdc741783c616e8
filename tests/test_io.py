"""gcnet.io point clouds: round trips, Open3D as the independent reader/writer, every supported
layout, unsafe pickles, and a clear error naming the path for every broken file."""

from __future__ import annotations

import os
import pickle
import zipfile

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcnet import io
from gcnet.errors import FileFormatError, UnsafeFileError
from strategies import clouds

o3d = pytest.importorskip("open3d")

WRITABLE = [".ply", ".pcd", ".xyz", ".npy"]


def cloud(n=50, dtype=np.float64, seed=0):
    return np.random.default_rng(seed).uniform(-2, 2, (n, 3)).astype(dtype)


def o3d_cloud(points):
    return o3d.t.geometry.PointCloud(o3d.core.Tensor(points))


# ------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("ext", WRITABLE)
@given(points=clouds(max_points=30))
def test_write_then_read_gives_the_same_array(tmp_path_factory, ext, points):
    path = tmp_path_factory.mktemp("rt") / f"cloud{ext}"
    io.write_points(path, points)
    back = io.read_points(path)
    assert back.shape == points.shape
    # Text has no precision of its own: .xyz comes back float64 but holds the same values.
    assert back.dtype == (np.float64 if ext == ".xyz" else points.dtype)
    assert np.array_equal(back.astype(points.dtype), points)


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".xyz"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_open3d_reads_what_we_write(tmp_path, ext, dtype):
    points = cloud(dtype=dtype)
    io.write_points(tmp_path / f"c{ext}", points)
    # Open3D's legacy reader returns zeros for float64 PCD fields, so PCD goes through t.io.
    if ext == ".pcd":
        theirs = o3d.t.io.read_point_cloud(str(tmp_path / f"c{ext}")).point.positions.numpy()
    else:
        theirs = np.asarray(o3d.io.read_point_cloud(str(tmp_path / f"c{ext}")).points)
    # Open3D parses text into float64: a float32 cloud's 9 digits come back as the same float32.
    np.testing.assert_array_equal(theirs.astype(dtype), points)


@pytest.mark.parametrize(
    "ext, options",
    [
        (".ply", {}),
        (".ply", {"write_ascii": True}),
        (".pcd", {}),
        (".pcd", {"write_ascii": True}),
        (".pcd", {"compressed": True}),
        (".xyz", {}),
        (".pts", {}),
    ],
    ids=["ply-binary", "ply-ascii", "pcd-binary", "pcd-ascii", "pcd-compressed", "xyz", "pts"],
)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_we_read_what_open3d_writes(tmp_path, ext, options, dtype):
    points = cloud(dtype=dtype)
    path = tmp_path / f"c{ext}"
    if ext in (".xyz", ".pts"):  # Open3D's tensor writer garbles float64 text: use the legacy one
        legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        assert o3d.io.write_point_cloud(str(path), legacy)
    else:
        assert o3d.t.io.write_point_cloud(str(path), o3d_cloud(points), **options)
    ours = io.read_points(path)
    binary = ext in (".ply", ".pcd") and not options.get("write_ascii")
    if binary:  # binary keeps the precision, and the dtype, exactly
        assert ours.dtype == dtype
        np.testing.assert_array_equal(ours, points)
    else:  # Open3D's text writers round to 6-10 significant digits
        np.testing.assert_allclose(ours, points, rtol=0, atol=1e-5)


def test_import_gcnet_io_does_not_import_open3d():
    import subprocess
    import sys

    code = "import sys, gcnet, gcnet.io, gcnet.evaluation; print('open3d' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


# --------------------------------------------------------------------------- other layouts


def ply_bytes(fmt, properties, body: np.ndarray) -> bytes:
    header = f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {len(body)}\n"
    header += "".join(f"property {t} {n}\n" for t, n in properties) + "end_header\n"
    return header.encode() + body.tobytes()


def test_binary_big_endian_ply_with_extra_properties(tmp_path):
    points = cloud(20, np.float32)
    record = np.dtype([("nx", ">f4"), ("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", "u1")])
    body = np.zeros(20, record)
    body["x"], body["y"], body["z"], body["nx"], body["red"] = *points.T, 1.0, 7
    (tmp_path / "c.ply").write_bytes(
        ply_bytes("binary_big_endian", [("float", "nx"), ("float", "x"), ("float", "y"), ("float", "z"), ("uchar", "red")], body)
    )
    back = io.read_points(tmp_path / "c.ply")
    assert back.dtype == np.float32 and back.dtype.isnative
    np.testing.assert_array_equal(back, points)


def test_ascii_ply_with_an_element_before_the_vertices(tmp_path):
    before = "element camera 2\nproperty float a\nproperty float b\n"
    text = "1 2\n3 4\n" + "0.5 1.5 2.5 9\n-1 -2 -3 9\n"
    vertex = "element vertex 2\n" + "".join(f"property double {a}\n" for a in "xyz") + "property int c\n"
    header = "ply\nformat ascii 1.0\n" + before + vertex + "end_header\n"
    (tmp_path / "c.ply").write_text(header + text)
    np.testing.assert_array_equal(io.read_points(tmp_path / "c.ply"), [[0.5, 1.5, 2.5], [-1, -2, -3]])


def test_ply_with_faces_before_vertices_goes_through_open3d(tmp_path):
    # A list property ahead of the vertices has no fixed size: the Open3D fallback reads it.
    header = (
        "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
        "element vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    (tmp_path / "c.ply").write_text(header + "3 0 1 2\n0 0 0\n1 0 0\n0 1 0\n")
    back = io.read_points(tmp_path / "c.ply")
    np.testing.assert_array_equal(back, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32))


def test_pcd_with_padding_fields_and_multi_count_fields(tmp_path):
    # PCL pads records with fields named "_", possibly several: names are not unique.
    points = cloud(10, np.float64)
    record = np.dtype([("x", "<f8"), ("_a", "<f4"), ("y", "<f8"), ("z", "<f8"), ("_b", "<f4"), ("h", "<u2", (3,))])
    body = np.zeros(10, record)
    body["x"], body["y"], body["z"] = points.T
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x _ y z _ h\nSIZE 8 4 8 8 4 2\nTYPE F F F F F U\nCOUNT 1 1 1 1 1 3\n"
        "WIDTH 10\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 10\nDATA binary\n"
    )
    (tmp_path / "c.pcd").write_bytes(header.encode() + body.tobytes())
    back = io.read_points(tmp_path / "c.pcd")
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back, points)


def test_integer_ply_coordinates_become_float64(tmp_path):
    body = np.array([(1, -2, 3), (70000, 0, -70000)], dtype=[("x", "<i4"), ("y", "<i4"), ("z", "<i4")])
    (tmp_path / "c.ply").write_bytes(ply_bytes("binary_little_endian", [("int", "x"), ("int", "y"), ("int", "z")], body))
    back = io.read_points(tmp_path / "c.ply")
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back, [[1, -2, 3], [70000, 0, -70000]])


def test_empty_but_valid_files_give_no_points(tmp_path):
    io.write_points(tmp_path / "e.ply", np.zeros((0, 3), np.float32))
    assert io.read_points(tmp_path / "e.ply").shape == (0, 3)
    (tmp_path / "e.bin").write_bytes(b"")
    assert io.read_points(tmp_path / "e.bin").shape == (0, 3)


def test_pts_with_point_count_and_extra_columns(tmp_path):
    (tmp_path / "c.pts").write_text("2\n1 2 3 0.5 10 20 30\n4 5 6 0.1 0 0 0\n")
    np.testing.assert_array_equal(io.read_points(tmp_path / "c.pts"), [[1, 2, 3], [4, 5, 6]])


def test_kitti_bin_drops_reflectance_and_keeps_float32(tmp_path):
    scan = np.random.default_rng(1).normal(size=(100, 4)).astype(np.float32)
    scan.tofile(tmp_path / "000000.bin")
    back = io.read_points(tmp_path / "000000.bin")
    assert back.dtype == np.float32 and back.flags.c_contiguous
    np.testing.assert_array_equal(back, scan[:, :3])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_npy_keeps_precision(tmp_path, dtype):
    points = cloud(dtype=dtype)
    np.save(tmp_path / "c.npy", points)
    back = io.read_points(tmp_path / "c.npy")
    assert back.dtype == dtype and np.array_equal(back, points)


def test_npz_prefers_the_points_key_else_takes_the_first_array(tmp_path):
    points = cloud()
    np.savez(tmp_path / "a.npz", normals=np.ones((50, 3)), points=points)
    np.testing.assert_array_equal(io.read_points(tmp_path / "a.npz"), points)
    np.savez(tmp_path / "b.npz", first=points, second=np.ones((50, 3)))
    np.testing.assert_array_equal(io.read_points(tmp_path / "b.npz"), points)


def test_real_pair_npy_and_pose(data_dir):
    import json

    for folder in sorted((data_dir / "pairs").iterdir()):
        meta = json.loads((folder / "meta.json").read_text())
        source = io.read_points(folder / "source.npy")
        assert source.dtype == np.float32 and source.shape == (meta["source_points"], 3)
        T = io.read_pose(folder / "T_target_source.txt")
        assert T.shape == (4, 4) and T.dtype == np.float64  # read_pose has checked its rigidity
        np.testing.assert_array_equal(T, np.loadtxt(folder / "T_target_source.txt"))


# --------------------------------------------------------------------------------- pickles


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_pickled_fragment_any_protocol(tmp_path, protocol):
    points = cloud()
    (tmp_path / "cloud_bin_0.pth").write_bytes(pickle.dumps(points, protocol=protocol))
    back = io.read_points(tmp_path / "cloud_bin_0.pth")
    assert back.dtype == np.float64 and np.array_equal(back, points)


def test_pickled_dict_with_points_and_scalars(tmp_path):
    points = cloud(dtype=np.float32)
    value = {"overlap": np.float32(0.5), "pcd": points, "name": "x"}
    (tmp_path / "f.pth").write_bytes(pickle.dumps(value, protocol=4))
    np.testing.assert_array_equal(io.read_points(tmp_path / "f.pth"), points)


@pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])
def test_torch_saved_numpy_fragment_reads_without_torch(tmp_path, zip_format):
    torch = pytest.importorskip("torch")
    points = cloud()
    torch.save(points, tmp_path / "f.pth", _use_new_zipfile_serialization=zip_format)
    np.testing.assert_array_equal(io.read_points(tmp_path / "f.pth"), points)


@pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])
def test_torch_saved_tensor_is_refused_with_a_clear_error(tmp_path, zip_format):
    torch = pytest.importorskip("torch")
    torch.save(torch.zeros(5, 3), tmp_path / "t.pth", _use_new_zipfile_serialization=zip_format)
    with pytest.raises(UnsafeFileError, match="torch"):
        io.read_points(tmp_path / "t.pth")


class _RunsCommand:
    """Pickles as a call of os.system: loading it with pickle.load would run the command."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _CallsEval:
    def __reduce__(self):
        return (eval, ("__import__('os').getcwd()",))


def _evil_payloads(marker):
    command = _RunsCommand(f"touch {marker}")
    plain = pickle.dumps(command, protocol=2)
    yield "plain", plain
    yield "nested in an array dict", pickle.dumps({"points": np.zeros((2, 3)), "x": command}, protocol=4)
    yield "eval", pickle.dumps(_CallsEval())
    magic = pickle.dumps(0x1950A86A20F9469CFC6C) + pickle.dumps(1001) + pickle.dumps({"little_endian": True})
    yield "after the legacy torch header", magic + plain
    with zipfile.ZipFile(marker.parent / "evil.zip", "w") as archive:
        archive.writestr("archive/data.pkl", plain)
        archive.writestr("archive/version", "3\n")
    yield "in a torch zip", (marker.parent / "evil.zip").read_bytes()
    # a protocol-2 bytes rebuild with a codec other than latin-1 (zlib could be a bomb)
    yield "codec", b"\x80\x02c_codecs\nencode\nq\x00X\x01\x00\x00\x00xX\x04\x00\x00\x00zlib\x86R."


def test_malicious_pickles_are_refused_without_running_anything(tmp_path):
    marker = tmp_path / "pwned"
    assert pickle.loads(pickle.dumps(_RunsCommand("true"))) == 0  # the payload would really run
    for name, payload in _evil_payloads(marker):
        path = tmp_path / f"evil-{name.replace(' ', '_')}.pth"
        path.write_bytes(payload)
        with pytest.raises(UnsafeFileError, match="refusing") as info:
            io.read_points(path)
        assert str(path) in str(info.value), name
        assert isinstance(info.value, ValueError)
        assert not marker.exists(), f"{name}: the pickle ran its command"


def test_object_array_in_npy_is_refused(tmp_path):
    np.save(tmp_path / "o.npy", np.array([None, 1], dtype=object), allow_pickle=True)
    with pytest.raises(UnsafeFileError, match="pickled"):
        io.read_points(tmp_path / "o.npy")


# ---------------------------------------------------------------------------------- errors


def _truncated(data: bytes, cut: int) -> bytes:
    return data[:-cut]


def _written(ext, **options):
    def make(path):
        if options.get("o3d"):
            o3d.t.io.write_point_cloud(str(path), o3d_cloud(cloud()), write_ascii=True)
        else:
            io.write_points(path, cloud())
        return path.read_bytes()

    return make


BROKEN = [
    ("garbage.ply", lambda p: b"garbage\x00\x01"),
    ("empty.ply", lambda p: b""),
    ("no-end.ply", lambda p: b"ply\nformat ascii 1.0\nelement vertex 3\n"),
    ("no-xyz.ply", lambda p: b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n1\n"),
    ("bad-line.ply", lambda p: b"ply\nformat ascii 1.0\nelement vertex 1\nproperty floot x\nend_header\n"),
    ("truncated-binary.ply", lambda p: _truncated(_written(".ply")(p), 7)),
    ("truncated-ascii.ply", lambda p: _truncated(_written(".ply", o3d=True)(p), 60)),
    ("garbage-ascii.ply", lambda p: _written(".ply", o3d=True)(p).replace(b"end_header\n", b"end_header\nfoo bar baz\n")),
    ("garbage.pcd", lambda p: b"hello world\n"),
    ("empty.pcd", lambda p: b""),
    ("truncated-binary.pcd", lambda p: _truncated(_written(".pcd")(p), 5)),
    ("truncated-ascii.pcd", lambda p: _truncated(_written(".pcd", o3d=True)(p), 60)),
    ("bad-type.pcd", lambda p: b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nWIDTH 0\nPOINTS 0\nDATA binary\n"),
    ("garbage.xyz", lambda p: b"1 2 3\nfoo bar baz\n"),
    ("short-line.xyz", lambda p: b"1 2 3\n4 5\n"),
    ("count-mismatch.pts", lambda p: b"3\n1 2 3\n4 5 6\n"),
    ("odd-size.bin", lambda p: np.zeros(10, np.float32).tobytes()),
    ("garbage.npy", lambda p: b"garbage"),
    ("truncated.npy", lambda p: _truncated(_written(".npy")(p), 50)),
    ("wrong-shape.npy", lambda p: (np.save(p, np.zeros((4, 4))), p.read_bytes())[1]),
    ("string.npy", lambda p: (np.save(p, np.array([["a", "b", "c"]])), p.read_bytes())[1]),
    ("not-a-zip.npz", lambda p: b"PK\x03\x04garbage"),
    ("empty.npz", lambda p: (np.savez(p), p.read_bytes())[1]),
    ("garbage.pth", lambda p: b"not a pickle at all"),
    ("truncated.pth", lambda p: pickle.dumps(cloud())[:-40]),
    ("not-an-array.pth", lambda p: pickle.dumps([1, 2, 3])),
]


@pytest.mark.parametrize("name, make", BROKEN, ids=[name for name, _ in BROKEN])
def test_broken_files_raise_a_format_error_naming_the_path(tmp_path, name, make):
    path = tmp_path / name
    payload = make(path)
    path.write_bytes(payload)
    with pytest.raises(FileFormatError) as info:
        io.read_points(path)
    assert str(path) in str(info.value)
    assert not isinstance(info.value, UnsafeFileError)


def test_unknown_extension_and_missing_file(tmp_path):
    (tmp_path / "c.obj").write_text("v 0 0 0\n")
    with pytest.raises(FileFormatError, match=r"c\.obj.*unknown point cloud extension '\.obj'"):
        io.read_points(tmp_path / "c.obj")
    with pytest.raises(FileNotFoundError, match="missing.ply"):
        io.read_points(tmp_path / "missing.ply")
    with pytest.raises(FileFormatError, match="writable"):
        io.write_points(tmp_path / "c.bin", cloud())


@pytest.mark.parametrize(
    "points, error", [(np.zeros((3, 2)), ValueError), (np.zeros((3, 3), np.int32), TypeError)], ids=["shape", "dtype"]
)
def test_write_points_validates_its_argument(tmp_path, points, error):
    with pytest.raises(error, match="points"):
        io.write_points(tmp_path / "c.ply", points)


@given(payload=st.binary(max_size=200), ext=st.sampled_from([".ply", ".pcd", ".npy", ".npz", ".pth", ".xyz", ".bin"]))
def test_random_bytes_never_escape_as_anything_but_a_format_error(tmp_path_factory, payload, ext):
    path = tmp_path_factory.mktemp("fuzz") / f"f{ext}"
    path.write_bytes(payload)
    try:
        points = io.read_points(path)
    except FileFormatError:
        return
    assert points.ndim == 2 and points.shape[1] == 3
