"""PLY and PCD point files: the header, the x/y/z columns of the body, and binary writers.

The common layouts are read here with numpy rather than through Open3D: Open3D reports a
truncated or malformed file only as a warning (on stdout) and still hands back an array, and
its ASCII writers keep 6 significant digits. Here the header says how many points and bytes to
expect, a short file is an error, and the file's float32/float64 precision is kept. Layouts
this module does not slice itself (list properties in or before the vertex element, PCD
binary_compressed) go to Open3D, imported only then, with the point count still checked.
"""

from __future__ import annotations

import numpy as np

from .errors import FileFormatError
from .extras import require

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_MAX_HEADER_LINES = 64  # a real header has about 11 lines; stop early on binary garbage


def _fail(path, message: str) -> FileFormatError:
    return FileFormatError(f"{path}: {message}")


def _xyz_dtype(types) -> np.dtype:
    # float32 files stay float32; double or wide-integer coordinates need float64.
    return np.result_type(np.float32, *types)


def _ascii_table(path, rows: list[bytes], n_rows: int, n_cols: int, what: str) -> np.ndarray:
    """(n_rows, n_cols) float64 from the first n_rows text rows, or a FileFormatError."""
    if len(rows) < n_rows:
        raise _fail(path, f"truncated: the header announces {n_rows} {what} but the file holds {len(rows)}")
    tokens = b" ".join(rows[:n_rows]).split()
    if len(tokens) != n_rows * n_cols:
        raise _fail(path, f"malformed: expected {n_rows} rows of {n_cols} values, found {len(tokens)} values")
    try:
        return np.array(tokens, dtype=np.float64).reshape(n_rows, n_cols)
    except ValueError as exc:
        raise _fail(path, f"malformed ASCII data ({exc})") from None


def _binary_table(path, data: bytes, offset: int, dtype: np.dtype, count: int, what: str) -> np.ndarray:
    need, have = count * dtype.itemsize, max(len(data) - offset, 0)
    if have < need:
        raise _fail(path, f"truncated: {count} {what} need {need} bytes of data, the file holds {have}")
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset)


def _columns(table: np.ndarray, names, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.stack([table[n] for n in names], axis=1), dtype=dtype)


def _with_open3d(path, expected: int) -> np.ndarray:
    # only here: `import gcnet` and the common formats never load Open3D
    o3d = require("open3d", f"reading {path} (list properties or compression)")

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(str(path))
    points = cloud.point.positions.numpy() if "positions" in cloud.point else np.zeros((0, 3), np.float32)
    if len(points) != expected:
        raise _fail(path, f"Open3D read {len(points)} points, the header announces {expected}")
    return np.ascontiguousarray(points)


# ---------------------------------------------------------------------------------------- PLY


def _ply_header(path, data: bytes):
    """(format, body offset, elements [(name, count, [(property, dtype str or None for lists)])])."""
    if not data.startswith(b"ply"):
        raise _fail(path, "not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header")
    newline = data.find(b"\n", end)
    if end < 0 or newline < 0:
        raise _fail(path, "malformed PLY header: no 'end_header' line")
    fmt, elements = None, []
    for number, line in enumerate(data[:end].decode("latin1").splitlines()[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        bad = _fail(path, f"malformed PLY header line {number}: {line.strip()!r}")
        if words[0] == "format":
            if len(words) != 3 or words[1] not in _PLY_FORMATS:
                raise bad
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise bad
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1:2] == ["list"] and len(words) == 5 and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
                elements[-1][2].append((words[4], None))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise bad
        else:
            raise bad
    if fmt is None:
        raise _fail(path, "malformed PLY header: no 'format' line")
    return fmt, newline + 1, elements


def read_ply(path) -> np.ndarray:
    data = open(path, "rb").read()
    fmt, offset, elements = _ply_header(path, data)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise _fail(path, "PLY file has no 'vertex' element")
    before, (_, count, props) = elements[: names.index("vertex")], elements[names.index("vertex")]
    types = dict(props)
    if any(types.get(axis) is None for axis in "xyz"):
        raise _fail(path, f"PLY vertex element lacks scalar x, y, z properties (has {list(types)})")
    out_dtype = _xyz_dtype(types[a] for a in "xyz")
    if any(t is None for _, _, ps in [*before, elements[names.index("vertex")]] for _, t in ps):
        return _with_open3d(path, count).astype(out_dtype, copy=False)  # list properties: variable-size rows
    if fmt == "ascii":
        rows = [r for r in data[offset:].splitlines() if r.strip()]
        skip = sum(c for _, c, _ in before)
        table = _ascii_table(path, rows[skip:], count, len(props), "vertices")
        columns = [p for p, _ in props]
        return np.ascontiguousarray(table[:, [columns.index(a) for a in "xyz"]], dtype=out_dtype)
    order = _PLY_FORMATS[fmt]
    record = lambda ps: np.dtype([(p, order + t) for p, t in ps])  # noqa: E731
    offset += sum(c * record(ps).itemsize for _, c, ps in before)
    return _columns(_binary_table(path, data, offset, record(props), count, "vertices"), "xyz", out_dtype)


def write_ply(path, points: np.ndarray) -> None:
    kind = "float" if points.dtype == np.float32 else "double"
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by gcnet\n"
        f"element vertex {len(points)}\n" + "".join(f"property {kind} {a}\n" for a in "xyz") + "end_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(points, dtype=points.dtype.newbyteorder("<")).tobytes())


# ---------------------------------------------------------------------------------------- PCD


def _pcd_header(path, data: bytes):
    fields, offset = {}, 0
    for _ in range(_PCD_MAX_HEADER_LINES):
        newline = data.find(b"\n", offset)
        if newline < 0:
            break
        line, offset = data[offset:newline].decode("latin1").strip(), newline + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key.upper() not in _PCD_KEYS:
            raise _fail(path, f"not a PCD file (unexpected header line {line[:40]!r})")
        fields[key.upper()] = values
        if key.upper() == "DATA":
            return fields, offset
    raise _fail(path, "not a PCD file (no DATA line in its header)")


def _pcd_layout(path, header):
    """(names, numpy dtype strings, counts, number of points, data kind), validated."""
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        kinds = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        width, height = int(header["WIDTH"][0]), int(header.get("HEIGHT", ["1"])[0])
        n = int(header.get("POINTS", [width * height])[0])
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise _fail(path, f"malformed PCD header ({type(exc).__name__}: {exc})") from None
    if not len(names) == len(sizes) == len(kinds) == len(counts) or n < 0:
        raise _fail(path, "malformed PCD header: FIELDS, SIZE, TYPE and COUNT disagree in length")
    types = []
    for name, kind, size in zip(names, kinds, sizes):
        code = {"F": "f", "I": "i", "U": "u"}.get(kind.upper())
        if code is None or size not in ((2, 4, 8) if code == "f" else (1, 2, 4, 8)):
            raise _fail(path, f"malformed PCD header: field {name!r} has TYPE {kind} SIZE {size}")
        types.append(f"{code}{size}")
    for axis in "xyz":
        if axis not in names or counts[names.index(axis)] != 1:
            raise _fail(path, f"PCD file lacks a scalar {axis!r} field (FIELDS {' '.join(names)})")
    if data_kind not in ("ascii", "binary", "binary_compressed"):
        raise _fail(path, f"malformed PCD header: unknown DATA {data_kind!r}")
    return names, types, counts, n, data_kind


def read_pcd(path) -> np.ndarray:
    data = open(path, "rb").read()
    header, offset = _pcd_header(path, data)
    names, types, counts, n, data_kind = _pcd_layout(path, header)
    out_dtype = _xyz_dtype(types[names.index(a)] for a in "xyz")
    if data_kind == "binary_compressed":
        return _with_open3d(path, n).astype(out_dtype, copy=False)
    if data_kind == "ascii":
        rows = [r for r in data[offset:].splitlines() if r.strip()]
        table = _ascii_table(path, rows, n, sum(counts), "points")
        starts = np.cumsum([0, *counts])
        return np.ascontiguousarray(table[:, [starts[names.index(a)] for a in "xyz"]], dtype=out_dtype)
    # Field names may repeat (PCL pads with "_" fields), so the record uses positional names.
    record = np.dtype([(f"f{k}", "<" + t, (c,) if c > 1 else ()) for k, (t, c) in enumerate(zip(types, counts))])
    table = _binary_table(path, data, offset, record, n, "points")
    return _columns(table, [f"f{names.index(a)}" for a in "xyz"], out_dtype)


def write_pcd(path, points: np.ndarray) -> None:
    size = points.dtype.itemsize
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
        f"SIZE {size} {size} {size}\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(points)}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA binary\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(points, dtype=points.dtype.newbyteorder("<")).tobytes())
