"""gcnet.io point clouds: round trips, Open3D as the independent reader/writer (where installed),
every supported layout, unsafe pickles, and a clear error naming the path for every broken file.

The file builders here (PLY with faces, ASCII PLY/PCD, compressed PCD) write their bytes with
numpy from known arrays, independently of gcnet's readers; tests/test_reader_fuzz.py mutates
them."""

from __future__ import annotations

from typing import NamedTuple

import os
import pickle
import subprocess
import sys
import tracemalloc
import zipfile

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcnet import io
from gcnet.errors import FileFormatError, GCNetError, UnsafeFileError
from strategies import clouds

try:  # Open3D is the optional second opinion; gcnet's readers do not need it
    import open3d as o3d
except ImportError:  # pragma: no cover - the classical install
    o3d = None
needs_open3d = pytest.mark.skipif(o3d is None, reason="needs Open3D (pip install '.[open3d]')")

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


@needs_open3d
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


@needs_open3d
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


# ------------------------------------------------------------ file builders (numpy, not gcnet)


class Built(NamedTuple):
    """A file's bytes and, per row of the points it holds, the byte ranges of that row."""

    data: bytes
    rows: list  # rows[k] = [(start, end), ...]


def mesh_faces(n_vertices: int, count: int, rng, mixed: bool = False) -> list:
    sizes = rng.choice([3, 4], count) if mixed else np.full(count, 3)
    return [rng.integers(0, n_vertices, k).tolist() for k in sizes]


def ply_mesh(points, faces, fmt="binary_little_endian", faces_first=False, count_type="uchar") -> Built:
    """A PLY with vertices (x, y, z, nx, red) and a face element of vertex index lists."""
    kind = {np.dtype(np.float32): "float", np.dtype(np.float64): "double"}[points.dtype]
    vertex_header = f"element vertex {len(points)}\n" + "".join(f"property {kind} {a}\n" for a in "xyz")
    vertex_header += "property float nx\nproperty uchar red\n"
    face_header = f"element face {len(faces)}\nproperty list {count_type} int vertex_indices\n"
    header = f"ply\nformat {fmt} 1.0\ncomment built by tests/test_io.py\n"
    header += (face_header + vertex_header if faces_first else vertex_header + face_header) + "end_header\n"
    if fmt == "ascii":
        vertex_lines = [f"{float(x)!r} {float(y)!r} {float(z)!r} {0.5 * k} {k % 256}\n" for k, (x, y, z) in enumerate(points)]
        face_lines = [" ".join(map(str, [len(f), *f])) + "\n" for f in faces]
        parts = face_lines + vertex_lines if faces_first else vertex_lines + face_lines
        data = header.encode() + "".join(parts).encode()
        start = len(header) + (sum(map(len, face_lines)) if faces_first else 0)
        ends = np.cumsum([len(line) for line in vertex_lines]) + start
        return Built(data, [[(int(e) - len(line), int(e))] for e, line in zip(ends, vertex_lines)])
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}[fmt]
    record = np.dtype([(a, order + points.dtype.str[1:]) for a in "xyz"] + [("nx", order + "f4"), ("red", "u1")])
    vertices = np.zeros(len(points), record)
    for k, a in enumerate("xyz"):
        vertices[a] = points[:, k]
    vertices["nx"], vertices["red"] = np.arange(len(points)) * 0.5, np.arange(len(points)) % 256
    count_dtype = np.dtype(order + {"uchar": "u1", "ushort": "u2", "uint": "u4", "int": "i4"}[count_type])
    face_bytes = b"".join(np.array(len(f), count_dtype).tobytes() + np.array(f, order + "i4").tobytes() for f in faces)
    body = face_bytes + vertices.tobytes() if faces_first else vertices.tobytes() + face_bytes
    start = len(header) + (len(face_bytes) if faces_first else 0)
    rows = [[(start + k * record.itemsize, start + (k + 1) * record.itemsize)] for k in range(len(points))]
    return Built(header.encode() + body, rows)


def ascii_pcd(points) -> Built:
    """An ascii PCD with fields x y z intensity (of the points' size), values written with repr (exact)."""
    size = points.dtype.itemsize
    header = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE {size} {size} {size} 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
              f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA ascii\n")
    lines = [f"{float(x)!r} {float(y)!r} {float(z)!r} {k}\n" for k, (x, y, z) in enumerate(points)]
    ends = np.cumsum([len(line) for line in lines]) + len(header)
    return Built((header + "".join(lines)).encode(), [[(int(e) - len(line), int(e))] for e, line in zip(ends, lines)])


def lzf_literals(data: bytes) -> bytes:
    """A valid LZF stream of literal runs only (up to 32 bytes each, a control byte of length - 1)."""
    return b"".join(bytes([len(data[k : k + 32]) - 1]) + data[k : k + 32] for k in range(0, len(data), 32))


def compressed_pcd(points, stream=None) -> Built:
    """A binary_compressed PCD of float32 x y z: the fields one after the other (all x, then all
    y, then all z), LZF-coded by ``lzf_literals`` unless ``stream`` is given."""
    points = np.asarray(points, np.float32)
    n = len(points)
    raw = np.ascontiguousarray(points.T, "<f4").tobytes()
    stream = lzf_literals(raw) if stream is None else stream
    header = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
              f"POINTS {n}\nDATA binary_compressed\n").encode()
    data = header + np.array([len(stream), len(raw)], "<u4").tobytes() + stream
    start = len(header) + 8
    # a literal byte at raw offset d sits at start + d + d // 32 + 1; it belongs to row (d % (4 n)) // 4
    rows = [[(start + d + d // 32 + 1, start + d + d // 32 + 2) for d in range(len(raw)) if (d % (4 * n)) // 4 == k]
            for k in range(n)]
    return Built(data, rows)


def test_ply_with_faces_before_vertices(tmp_path):
    # A list property ahead of the vertices has no fixed size: every face row is parsed.
    header = (
        "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
        "element vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    (tmp_path / "c.ply").write_text(header + "3 0 1 2\n0 0 0\n1 0 0\n0 1 0\n")
    back = io.read_points(tmp_path / "c.ply")
    np.testing.assert_array_equal(back, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32))


MESH_LAYOUTS = [
    dict(fmt="binary_little_endian"),
    dict(fmt="binary_big_endian"),
    dict(fmt="binary_little_endian", faces_first=True, count_type="int"),
    dict(fmt="binary_big_endian", faces_first=True, count_type="ushort"),
    dict(fmt="ascii"),
    dict(fmt="ascii", faces_first=True),
]


@pytest.mark.parametrize("layout", MESH_LAYOUTS, ids=lambda d: "-".join(map(str, d.values())))
@pytest.mark.parametrize("mixed", [False, True], ids=["triangles", "triangles+quads"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ply_with_list_properties_is_read_natively(tmp_path, monkeypatch, layout, mixed, dtype):
    monkeypatch.setitem(sys.modules, "open3d", None)  # was handed to Open3D; now read without it
    rng = np.random.default_rng(3)
    points = cloud(40, dtype, seed=4)
    (tmp_path / "m.ply").write_bytes(ply_mesh(points, mesh_faces(40, 25, rng, mixed), **layout).data)
    back = io.read_points(tmp_path / "m.ply")
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, points)


@needs_open3d
@pytest.mark.parametrize("ascii", [False, True], ids=["binary", "ascii"])
def test_we_read_the_vertices_of_a_mesh_open3d_writes(tmp_path, ascii):
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=0.7, resolution=6)
    mesh.compute_vertex_normals()
    mesh.paint_uniform_color([0.2, 0.5, 0.9])
    assert o3d.io.write_triangle_mesh(str(tmp_path / "s.ply"), mesh, write_ascii=ascii)
    assert b"property list" in (tmp_path / "s.ply").read_bytes()[:1000]
    vertices = np.asarray(mesh.vertices)
    back = io.read_points(tmp_path / "s.ply")
    assert back.shape == vertices.shape
    np.testing.assert_allclose(back, vertices, rtol=0, atol=1e-6 if ascii else 1e-7)


def _error(path) -> str:
    with pytest.raises(FileFormatError) as info:
        io.read_points(path)
    assert str(info.value).startswith(str(path)), info.value
    return str(info.value)


def test_ply_with_faces_cut_in_half_is_an_error(tmp_path):
    # Issue 16 item 3: Open3D returned (500, 3) with rows 250+ uninitialised.
    data = ply_mesh(cloud(500, np.float32), mesh_faces(500, 20, np.random.default_rng(0))).data
    (tmp_path / "half.ply").write_bytes(data[: len(data) // 2])
    assert "truncated at byte" in _error(tmp_path / "half.ply")


def test_ply_with_faces_and_a_garbage_body_is_an_error(tmp_path):
    built = ply_mesh(cloud(500, np.float32), mesh_faces(500, 300, np.random.default_rng(0)))
    header = built.data[: built.rows[0][0][0]]
    garbage = np.random.default_rng(1).integers(0, 256, len(built.data) - len(header), np.uint8).tobytes()
    (tmp_path / "garbage.ply").write_bytes(header + garbage)
    _error(tmp_path / "garbage.ply")


def test_ply_list_length_of_2_to_the_32_minus_1_is_an_error(tmp_path):
    built = ply_mesh(cloud(30, np.float32), mesh_faces(30, 5, np.random.default_rng(0)), count_type="uint")
    face_start = built.rows[-1][0][1]  # the first face's length follows the last vertex
    data = bytearray(built.data)
    data[face_start : face_start + 4] = (2**32 - 1).to_bytes(4, "little")
    (tmp_path / "huge-list.ply").write_bytes(bytes(data))
    message = _error(tmp_path / "huge-list.ply")
    assert f"from byte {face_start}" in message and "runs past the end" in message


def test_ply_faces_that_name_missing_vertices_are_an_error(tmp_path):
    # what a misread body looks like: the element sizes add up, the indices do not
    for fmt in ("binary_little_endian", "ascii"):
        (tmp_path / "f.ply").write_bytes(ply_mesh(cloud(10, np.float32), [[0, 1, 10]], fmt=fmt).data)
        assert "refers to vertex 10, but there are 10 vertices" in _error(tmp_path / "f.ply")


@pytest.mark.parametrize("kind", ["ply", "pcd"])
def test_ascii_rows_are_checked_one_by_one(tmp_path, kind):
    # Issue 16 item 3: 4 values on one row and 2 on the next used to pass (only the total was counted).
    if kind == "ply":
        header = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    else:
        header = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n"
    path = tmp_path / f"rows.{kind}"
    path.write_text(header + "1 2 3 4\n5 6\n")
    line = header.count("\n") + 1
    assert f"line {line}: expected 3 values" in _error(path)


TEXT_KINDS = ["ply", "pcd", "xyz", "csv", "pts"]


def _text_file(kind: str, points: np.ndarray) -> bytes:
    rows = points.tolist()
    return {"ply": lambda: ply_mesh(points, [], fmt="ascii").data, "pcd": lambda: ascii_pcd(points).data,
            "xyz": lambda: b"".join(f"{x!r} {y!r} {z!r}\n".encode() for x, y, z in rows),
            "csv": lambda: b"x,y,z\n" + b"".join(f"{x!r},{y!r},{z!r}\r\n".encode() for x, y, z in rows),
            "pts": lambda: f"{len(rows)}\n".encode() + b"".join(f"{x!r} {y!r} {z!r} 7\n".encode() for x, y, z in rows),
            }[kind]()


@pytest.mark.parametrize("kind", ["ply", "pcd", "xyz"])
def test_ascii_files_with_more_rows_are_errors(tmp_path, kind):
    points = cloud(5, np.float64)
    data = _text_file(kind, points)
    path = tmp_path / f"c.{kind}"
    path.write_bytes(data)
    np.testing.assert_array_equal(io.read_points(path), points)
    if kind != "xyz":  # .xyz has no count: more lines are more points
        path.write_bytes(data + data.splitlines(keepends=True)[-1])
        assert "more rows than the header announces" in _error(path)


@pytest.mark.parametrize("kind", TEXT_KINDS)
def test_a_last_line_without_a_line_break_is_read_when_whole(tmp_path, kind):
    """Many writers omit the final line break: the file without it is the same file."""
    points = cloud(5, np.float64)
    data = _text_file(kind, points)
    path = tmp_path / f"c.{kind}"
    path.write_bytes(data.rstrip(b"\r\n"))
    np.testing.assert_array_equal(io.read_points(path), points)


@pytest.mark.parametrize("kind", ["xyz", "csv"])
def test_a_cut_inside_the_last_value_reads_as_the_number_left(tmp_path, kind):
    """A cut inside the last value leaves a whole row: it reads as the number its digits make
    (no reader can tell), the rows before exactly."""
    points = cloud(5, np.float64)
    data = _text_file(kind, points).rstrip(b"\r\n")
    path = tmp_path / f"c.{kind}"
    path.write_bytes(data[:-3])
    words = data[:-3].rsplit(b"\n", 1)[-1].replace(b",", b" ").split()
    assert len(words) == 3 and len(data.rsplit(b"\n", 1)[-1].replace(b",", b" ").split()) == 3
    expected = points.copy()
    expected[-1, 2] = float(words[2])
    assert expected[-1, 2] != points[-1, 2]
    np.testing.assert_array_equal(io.read_points(path), expected)


@pytest.mark.parametrize("kind", TEXT_KINDS)
def test_a_last_line_with_fewer_values_is_refused_as_truncated(tmp_path, kind):
    points = cloud(5, np.float64)
    data = _text_file(kind, points).rstrip(b"\r\n")
    path = tmp_path / f"c.{kind}"
    last_value = data.rsplit(b" " if kind != "csv" else b",", 1)[0]  # the last line loses its last value
    path.write_bytes(last_value)
    line = last_value.count(b"\n") + 1
    message = _error(path)
    assert str(path) in message and f"line {line}:" in message and "truncated?" in message


def test_binary_files_longer_than_their_header_says_are_errors(tmp_path):
    for ext in (".ply", ".pcd"):
        io.write_points(tmp_path / f"c{ext}", cloud(10, np.float32))
        data = (tmp_path / f"c{ext}").read_bytes()
        (tmp_path / f"c{ext}").write_bytes(data + bytes(12) + b"\x01")
        assert "follow the" in _error(tmp_path / f"c{ext}")
        (tmp_path / f"c{ext}").write_bytes(data + b"\n")  # a final newline is tolerated
        np.testing.assert_array_equal(io.read_points(tmp_path / f"c{ext}"), cloud(10, np.float32))


def test_compressed_pcd_is_read_without_open3d(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)
    points = cloud(30, np.float32)
    (tmp_path / "c.pcd").write_bytes(compressed_pcd(points).data)
    back = io.read_points(tmp_path / "c.pcd")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, points)


def test_lzf_back_references_short_long_and_overlapping(tmp_path):
    # "abcd" literal, then a short back-reference (length 4, distance 4: "abcd"), then a long
    # overlapping one (length 7 + 2 + 2 = 11 from distance 2: "cdcdcdcdcdc"), then one literal "z"
    stream = bytes([3]) + b"abcd" + bytes([(4 - 2) << 5, 4 - 1]) + bytes([7 << 5, 11 - 9, 2 - 1]) + bytes([0]) + b"z"
    raw = b"abcd" + b"abcd" + b"cdcdcdcdcdc" + b"z"
    assert len(raw) == 20
    points = np.frombuffer(raw[:12], "<f4").reshape(1, 3)  # one point of five float32 fields: x y z _ _
    header = (b"VERSION 0.7\nFIELDS x y z _ _\nSIZE 4 4 4 4 4\nTYPE F F F F F\nCOUNT 1 1 1 1 1\n"
              b"WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary_compressed\n")
    (tmp_path / "lzf.pcd").write_bytes(header + np.array([len(stream), len(raw)], "<u4").tobytes() + stream)
    np.testing.assert_array_equal(io.read_points(tmp_path / "lzf.pcd"), points)
    # a back-reference to before the start of the output, and a stream one byte short
    (tmp_path / "bad.pcd").write_bytes(header + np.array([3, 20], "<u4").tobytes() + bytes([0x20, 5, 0]))
    assert "before the start" in _error(tmp_path / "bad.pcd")
    (tmp_path / "short.pcd").write_bytes(header + np.array([len(stream) - 2, len(raw)], "<u4").tobytes() + stream[:-2])
    assert "decompresses to 19 bytes, 20 declared" in _error(tmp_path / "short.pcd")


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


@pytest.mark.parametrize("kind", ["I", "U"])
def test_64_bit_integer_pcd_coordinates_are_read_exactly_or_refused(tmp_path, kind):
    values = np.array([[1, 2, 3], [2**53, 0, 7]], "<i8" if kind == "I" else "<u8")
    header = (f"VERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE {kind} {kind} {kind}\nCOUNT 1 1 1\n"
              "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n").encode()
    (tmp_path / "c.pcd").write_bytes(header + values.tobytes())
    back = io.read_points(tmp_path / "c.pcd")
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back, [[1.0, 2.0, 3.0], [2.0**53, 0.0, 7.0]])
    values[1, 1] = 2**53 + 1  # float64 would round it to 2**53
    (tmp_path / "c.pcd").write_bytes(header + values.tobytes())
    assert "2**53" in _error(tmp_path / "c.pcd")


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


def test_pair_folder_npy_and_pose(pair_folder):
    """The shared data's pair files (conftest's `pair_folder`: the real ones where
    ../shared/data is, numpy-written ones in their layout everywhere): .npy clouds and the
    T_target_source.txt pose, against numpy's own readers and, for the synthetic files, the
    values written."""
    import json

    root, truth = pair_folder
    for folder in sorted(root.iterdir()):
        meta = json.loads((folder / "meta.json").read_text())
        source = io.read_points(folder / "source.npy")
        assert source.dtype == np.float32 and source.shape == (meta["source_points"], 3)
        np.testing.assert_array_equal(source, np.load(folder / "source.npy"))
        T = io.read_pose(folder / "T_target_source.txt")
        assert T.shape == (4, 4) and T.dtype == np.float64  # read_pose has checked its rigidity
        np.testing.assert_array_equal(T, np.loadtxt(folder / "T_target_source.txt"))
        if truth is not None:
            source_w, _, T_w, _ = truth.pairs[folder.name]
            np.testing.assert_array_equal(source, source_w)
            np.testing.assert_allclose(T, T_w, rtol=0, atol=1e-12)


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


def _written(ext):
    def make(path):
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
    ("truncated-ascii.ply", lambda p: _truncated(ply_mesh(cloud(), [], fmt="ascii").data, 60)),
    ("garbage-ascii.ply",
     lambda p: ply_mesh(cloud(), [], fmt="ascii").data.replace(b"end_header\n", b"end_header\nfoo bar baz\n")),
    ("garbage.pcd", lambda p: b"hello world\n"),
    ("empty.pcd", lambda p: b""),
    ("truncated-binary.pcd", lambda p: _truncated(_written(".pcd")(p), 5)),
    ("truncated-ascii.pcd", lambda p: _truncated(ascii_pcd(cloud()).data, 60)),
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
    "points, error", [(np.zeros((3, 2)), ValueError), (np.zeros((3, 3), np.bool_), TypeError)], ids=["shape", "dtype"]
)
def test_write_points_validates_its_argument(tmp_path, points, error):
    with pytest.raises(error, match="points"):
        io.write_points(tmp_path / "c.ply", points)


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".npy", ".xyz"])
def test_integer_points_are_written_as_their_float64_values(tmp_path, ext):
    values = np.array([[1, -2, 3], [2**31 - 1, 0, -(2**31)]], np.int32)  # beyond float32's exact 2**24
    io.write_points(tmp_path / f"c{ext}", values)
    back = io.read_points(tmp_path / f"c{ext}")
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back, values.astype(np.float64))


@pytest.mark.parametrize("dtype", ["<f2", ">f2", "<i8", ">u4", "i1"])
def test_npy_of_any_real_dtype_is_read_exactly(tmp_path, dtype):
    values = np.array([[1, 2, 3], [100, 0, 7], [-3, 5, 1]]).astype(dtype) if "u" not in dtype else \
        np.array([[1, 2, 3], [4_000_000_000, 0, 7]]).astype(dtype)
    np.save(tmp_path / "c.npy", values)
    back = io.read_points(tmp_path / "c.npy")
    assert back.dtype == (np.float32 if "f2" in dtype else np.float64) and back.dtype.isnative
    np.testing.assert_array_equal(back, values.astype(np.float64))


def test_npy_integers_float64_cannot_hold_are_refused_naming_the_file(tmp_path):
    values = np.zeros((3, 3), np.int64)
    values[1, 2] = -(2**53) - 1
    np.save(tmp_path / "c.npy", values)
    assert "2**53" in _error(tmp_path / "c.npy")
    np.save(tmp_path / "c.npy", np.zeros((3, 3), np.bool_))
    assert "bool" in _error(tmp_path / "c.npy")


@given(payload=st.binary(max_size=200), ext=st.sampled_from([".ply", ".pcd", ".npy", ".npz", ".pth", ".xyz", ".bin"]))
def test_random_bytes_never_escape_as_anything_but_a_format_error(tmp_path_factory, payload, ext):
    path = tmp_path_factory.mktemp("fuzz") / f"f{ext}"
    path.write_bytes(payload)
    try:
        points = io.read_points(path)
    except FileFormatError:
        return
    assert points.ndim == 2 and points.shape[1] == 3


# -------------------------------------------------------------- sizes declared beyond the file


def _peak_bytes(function) -> int:
    """Peak memory traced while calling ``function`` (numpy reports its array data to tracemalloc)."""
    tracemalloc.start()
    try:
        function()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak


def _refused_cheaply(path, error=FileFormatError) -> str:
    messages = []

    def read():
        with pytest.raises(error) as info:
            io.read_points(path)
        messages.append(str(info.value))

    assert _peak_bytes(read) < 20e6
    assert messages[0].startswith(str(path))
    return messages[0]


def test_a_36_byte_pickle_cannot_allocate_gigabytes(tmp_path):
    # Issue 16 item 4: numpy.ndarray((10**8, 3)) was admitted and returned 2.4 GB of uninitialised memory.
    payload = b"\x80\x02cnumpy\nndarray\nJ\x00\xe1\xf5\x05K\x03\x86\x85R."
    assert pickle.loads(payload).shape == (10**8, 3)  # what a plain unpickler builds
    (tmp_path / "bomb.pth").write_bytes(payload)
    assert "never from a bare shape" in _refused_cheaply(tmp_path / "bomb.pth", UnsafeFileError)
    # the same through _reconstruct with a shape, and an array state shorter than its shape
    reconstruct = b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nJ\x00\xe1\xf5\x05K\x03\x86U\x01b\x87R."
    (tmp_path / "bomb2.pth").write_bytes(reconstruct)
    assert "never from a bare shape" in _refused_cheaply(tmp_path / "bomb2.pth", UnsafeFileError)
    state = pickle.dumps(np.zeros((2, 3))).replace(b"K\x02K\x03\x86", b"J\x00\xe1\xf5\x05K\x03\x86")
    assert state != pickle.dumps(np.zeros((2, 3)))
    (tmp_path / "short-state.pth").write_bytes(state)
    assert "needs 2400000000 bytes of data, the file holds 48" in _refused_cheaply(tmp_path / "short-state.pth")


def test_pickled_object_arrays_are_refused(tmp_path):
    # numpy segfaults on an object array whose state is shorter than its shape: none are built
    (tmp_path / "objects.pth").write_bytes(pickle.dumps(np.array([[1.0, None, 3.0]], dtype=object)))
    assert "only numeric and boolean arrays" in _refused_cheaply(tmp_path / "objects.pth", UnsafeFileError)


@pytest.mark.parametrize("points", [10**8, 10**12])
def test_npy_header_claiming_more_points_than_the_file_holds(tmp_path, points):
    # Issue 16 item 4: np.load allocated what the header claimed (or raised MemoryError).
    np.save(tmp_path / "c.npy", np.zeros((2, 3)))
    data = (tmp_path / "c.npy").read_bytes()
    lie = data.replace(b"(2, 3)", f"({points}, 3)".encode())
    header_end = lie.index(b"\n") + 1
    lie = lie[:8] + (header_end - 10).to_bytes(2, "little") + lie[10:]  # keep the header length honest
    (tmp_path / "lie.npy").write_bytes(lie)
    message = _refused_cheaply(tmp_path / "lie.npy")
    assert f"shape ({points}, 3)" in message and "the file holds 48" in message


def test_npy_header_numpy_cannot_tokenize(tmp_path):
    # Issue 16 item 6: np.load leaked tokenize.TokenError for an unterminated header.
    header = b"{'descr': ('<f8',"
    header += b" " * (63 - len(header)) + b"\n"
    (tmp_path / "c.npy").write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + bytes(48))
    assert "malformed .npy header" in _error(tmp_path / "c.npy")


def _corrupt_npz(path) -> None:
    """A deflated .npz whose member data starts with block type 3 (reserved: "invalid block type")."""
    np.savez_compressed(path, points=cloud(200))
    data = bytearray(path.read_bytes())
    name_length, extra_length = (int.from_bytes(data[k : k + 2], "little") for k in (26, 28))  # local header
    start = 30 + name_length + extra_length
    data[start : start + 4] = b"\xff\xff\xff\xff"
    path.write_bytes(bytes(data))


def test_npz_with_a_corrupt_deflate_stream(tmp_path):
    # Issue 16 item 6: zlib.error escaped from np.load.
    _corrupt_npz(tmp_path / "c.npz")
    assert "zlib" in _error(tmp_path / "c.npz")


def test_npz_member_declaring_more_than_deflate_can_hold(tmp_path):
    import io as stdlib_io

    member = stdlib_io.BytesIO()
    np.save(member, np.zeros((10, 3)))
    with zipfile.ZipFile(tmp_path / "c.npz", "w", zipfile.ZIP_DEFLATED) as archive:  # no zip64 fields
        archive.writestr("points.npy", member.getvalue())
    with zipfile.ZipFile(tmp_path / "c.npz") as archive:
        info = archive.infolist()[0]
    data = bytearray((tmp_path / "c.npz").read_bytes())
    # the uncompressed size of the local and central headers (after crc and compressed size)
    for signature, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        at = data.index(signature) + offset
        assert int.from_bytes(data[at : at + 4], "little") == info.file_size
        data[at : at + 4] = (2**31).to_bytes(4, "little")
    (tmp_path / "c.npz").write_bytes(bytes(data))
    assert "more than" in _refused_cheaply(tmp_path / "c.npz")


def test_compressed_pcd_declaring_2_to_the_30_points(tmp_path):
    # Issue 16 item 4: Open3D tried to allocate 12 GB for a 100-byte file.
    built = compressed_pcd(cloud(4, np.float32)).data
    lie = built.replace(b"WIDTH 4\n", f"WIDTH {2**30}\n".encode()).replace(b"POINTS 4\n", f"POINTS {2**30}\n".encode())
    (tmp_path / "lie.pcd").write_bytes(lie)
    assert "declares 48 uncompressed bytes" in _refused_cheaply(tmp_path / "lie.pcd")
    # sizes that agree with the header (10**6 points: 12 MB) but not with what 10 bytes of LZF can hold
    header = lie[: lie.index(b"DATA")].replace(f"{2**30}".encode(), b"1000000") + b"DATA binary_compressed\n"
    (tmp_path / "lie2.pcd").write_bytes(header + np.array([10, 12 * 10**6], "<u4").tobytes() + bytes(10))
    assert "10 bytes of LZF cannot hold" in _refused_cheaply(tmp_path / "lie2.pcd")


@pytest.mark.parametrize("count", ["1000000000000", "1e12", "-1"])
def test_pcd_count_that_is_not_a_small_integer(tmp_path, count):
    # Issue 16 item 6: COUNT 1e12 raised numpy's ValueError without the file name.
    header = (f"VERSION 0.7\nFIELDS x y z h\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 {count}\nWIDTH 2\nHEIGHT 1\n"
              "POINTS 2\nDATA binary\n")
    (tmp_path / "c.pcd").write_bytes(header.encode() + bytes(40))
    _refused_cheaply(tmp_path / "c.pcd")


def test_ply_element_count_beyond_the_file(tmp_path):
    built = ply_mesh(cloud(5, np.float32), mesh_faces(5, 3, np.random.default_rng(0)))
    for lie in (b"element face 1000000000000\n", b"element vertex 4294967295\n"):
        key = lie.split()[1]
        data = built.data.replace(b"element " + key + (b" 3\n" if key == b"face" else b" 5\n"), lie)
        (tmp_path / "c.ply").write_bytes(data)
        assert "truncated at byte" in _refused_cheaply(tmp_path / "c.ply")


# -------------------------------------------------------------------- one family of errors


def test_file_errors_are_gcnet_errors_and_value_errors():
    assert issubclass(FileFormatError, GCNetError) and issubclass(FileFormatError, ValueError)
    assert issubclass(UnsafeFileError, FileFormatError)


def test_a_parser_error_of_any_type_names_the_file(tmp_path, monkeypatch):
    def broken_parser(path):
        raise RuntimeError("\x1b[1;31m[Open3D Error] read failed\x1b[0m")

    monkeypatch.setitem(io._READERS, ".ply", broken_parser)
    (tmp_path / "c.ply").write_bytes(b"ply\n")
    message = _error(tmp_path / "c.ply")
    assert "RuntimeError" in message and "read failed" in message


def test_cli_reports_a_broken_file_in_one_line(tmp_path, capsys):
    # Issue 16 item 6: a zlib.error from a broken .npz ended `gcnet register` in a traceback.
    from gcnet import cli

    io.write_points(tmp_path / "good.npy", cloud())
    _corrupt_npz(tmp_path / "bad.npz")
    assert cli.main(["register", str(tmp_path / "bad.npz"), str(tmp_path / "good.npy")]) == 2
    stderr = capsys.readouterr().err
    assert stderr.count("\n") == 1 and stderr.startswith(f"gcnet register: error: {tmp_path / 'bad.npz'}: ")


def test_cli_turns_any_error_escaping_a_reader_into_one_line(tmp_path, monkeypatch, capsys):
    from gcnet import cli

    io.write_points(tmp_path / "good.npy", cloud())
    (tmp_path / "c.ply").write_bytes(b"ply\n")

    def out_of_memory(path):
        raise MemoryError("\x1b[31mcannot allocate\x1b[0m\n  21.8 TiB")

    monkeypatch.setitem(io._READERS, ".ply", out_of_memory)
    assert cli.main(["register", str(tmp_path / "c.ply"), str(tmp_path / "good.npy")]) == 2
    stderr = capsys.readouterr().err
    assert stderr == "gcnet register: error: MemoryError: cannot allocate 21.8 TiB\n"


def test_cli_keeps_the_traceback_of_a_bug_outside_the_readers(monkeypatch):
    from gcnet import cli
    import gcnet.cli.register

    def buggy(args):
        raise KeyError("a bug")

    monkeypatch.setattr(gcnet.cli.register, "run", buggy)
    with pytest.raises(KeyError):
        cli.main(["register", "a.npy", "b.npy"])


# ------------------------------------------------------------------ found by the reader fuzz


def test_pickle_that_lost_a_byte_inside_its_frame(tmp_path):
    # protocol 4+: the stock unpickler read on past the data; the frame length says it is short
    payload = pickle.dumps(cloud(), protocol=5)
    middle = payload.index(cloud().tobytes()) + 100
    (tmp_path / "c.pth").write_bytes(payload[:middle] + payload[middle + 1 :])
    assert "frame declares" in _error(tmp_path / "c.pth")


def test_bytes_after_the_pickle_are_an_error(tmp_path):
    (tmp_path / "c.pth").write_bytes(pickle.dumps(cloud(), protocol=2) + b"\x00")
    assert "bytes follow the end of the pickle" in _error(tmp_path / "c.pth")


def test_pickled_dtype_with_a_byte_order_that_does_not_fit(tmp_path):
    payload = pickle.dumps(cloud(), protocol=5)
    order = payload.index(b"\x8c\x01<") + 2  # the dtype state's byte order: "<" -> "|"
    (tmp_path / "c.pth").write_bytes(payload[:order] + b"|" + payload[order + 1 :])
    assert "refusing dtype state" in _error(tmp_path / "c.pth")


def test_big_endian_float32_npy_stays_float32(tmp_path):
    points = cloud(dtype=np.float32)
    np.save(tmp_path / "c.npy", points.astype(">f4"))
    back = io.read_points(tmp_path / "c.npy")
    assert back.dtype == np.float32 and back.dtype.isnative
    np.testing.assert_array_equal(back, points)


def test_xyz_lines_must_have_the_same_columns(tmp_path):
    # a lost line break runs two lines into one: "1 2 3 4 5 6" would read as one point
    (tmp_path / "c.xyz").write_text("1 2 3\n4 5 6 7 8 9\n")
    assert "line 2: 6 values, the first line has 3" in _error(tmp_path / "c.xyz")


@pytest.mark.parametrize("kind", ["ply", "pcd"])
def test_ascii_value_beyond_the_declared_float32(tmp_path, kind):
    points = cloud(4, np.float32)
    data = (ply_mesh(points, [], fmt="ascii") if kind == "ply" else ascii_pcd(points)).data
    first = repr(float(points[0, 0])).encode()
    path = tmp_path / f"c.{kind}"
    path.write_bytes(data.replace(first, b"1e39", 1))  # float32 holds up to 3.4e38
    line = data[: data.index(first)].count(b"\n") + 1
    assert f"line {line}: 1e+39 does not fit the declared float32" in _error(path)
