"""PLY and PCD point files: the header, the x/y/z columns of the body, and binary writers.

Every layout is read here with numpy, strictly: the header says how many rows and bytes to
expect, and the body must hold exactly that. PLY: ASCII and binary (either byte order), every
element parsed in order, list properties (faces) included, so that the vertices are found where
the header puts them and a truncated, padded or inconsistent body is an error; ASCII rows are
checked one by one. PCD: ascii, binary and binary_compressed (LZF, decompressed here). Declared
sizes are checked against the file's size before anything is allocated. Errors are
:class:`~gcnet.errors.FileFormatError` s naming the file and the line or byte offset.

Open3D is not used: it reports a truncated or malformed file only as a warning and still hands
back an array (with uninitialised rows for a PLY cut short), and its ASCII writers keep 6
significant digits.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

from . import _atomic
from ._validation import EXACT_INTEGER
from .errors import FileFormatError

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_FACE_LISTS = ("vertex_indices", "vertex_index")  # face -> vertex indices, checked in range
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_MAX_HEADER_LINES = 64  # a real header has about 11 lines; stop early on binary garbage
_TRAILING_OK = b" \t\r\n\x00"  # what may follow the last row (some writers end with a newline)
_LZF_MAX_RATIO = 88  # LZF's longest back-reference: 3 bytes -> 264 bytes


def _fail(path, message: str) -> FileFormatError:
    return FileFormatError(f"{path}: {message}")


def _xyz_dtype(types) -> np.dtype:
    # float32 files stay float32; double or wide-integer coordinates need float64.
    return np.result_type(np.float32, *types)


def _is_count(word: str) -> bool:
    return word.isascii() and word.isdigit()


def _check_trailing(path, data: bytes, offset: int, what: str) -> None:
    rest = data[offset:]
    if rest.strip(_TRAILING_OK):
        raise _fail(path, f"byte {offset}: {len(rest)} bytes follow the {what} the header declares")


# ------------------------------------------------------------------------------ ASCII rows

_WHITESPACE = np.zeros(256, bool)
_WHITESPACE[list(b" \t\n\r\x0b\x0c")] = True  # what bytes.split() splits on


class _TextRows:
    """The non-blank lines of a text body, each a row: all tokens in one flat list, and per row
    its line number in the file and its number of tokens (found with numpy, not line by line)."""

    def __init__(self, path, data: bytes, offset: int, first_line: int):
        body = data[offset:]
        self.tokens = body.split()
        # Many writers omit the final line break: the last row is then read if it is whole (the
        # row checks below say "truncated?" when it is not).
        self.unterminated = bool(self.tokens) and not _WHITESPACE[body[-1]]
        buffer = np.frombuffer(body, np.uint8)
        space = _WHITESPACE[buffer]
        token_starts = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
        breaks = (buffer == 10) | ((buffer == 13) & (np.append(buffer[1:], 0) != 10))  # \n, \r\n, lone \r
        line_of_byte = np.cumsum(breaks) - breaks
        lines, self.counts = np.unique(line_of_byte[token_starts], return_counts=True)
        self.lines = lines + first_line
        self.ends = np.cumsum(self.counts)
        self.last_line = first_line + int(breaks.sum())

    def __len__(self) -> int:
        return len(self.counts)

    def cut_short(self, k: int) -> str:
        """The note "(truncated?)" for an error in row ``k`` when it is the last and the file ends
        inside it: a short last row is then most likely a file cut short."""
        if self.unterminated and k == len(self) - 1:
            return ", and the file ends there without a line break (truncated?)"
        return ""

    def row(self, k: int) -> list[bytes]:
        return self.tokens[self.ends[k] - self.counts[k] : self.ends[k]]

    def take(self, path, start: int, count: int, what: str) -> range:
        """Rows start .. start + count, which must exist."""
        if len(self) - start < count:
            raise _fail(path, f"truncated at line {self.last_line}: the header announces {count} {what}, "
                              f"the file holds {max(len(self) - start, 0)}")
        return range(start, start + count)

    def no_more_than(self, path, used: int, what: str) -> None:
        if len(self) > used:
            raise _fail(path, f"line {self.lines[used]}: more rows than the header announces ({what})")

    def floats(self, path, rows: range, width: int, what: str) -> np.ndarray:
        """(len(rows), width) float64 of rows of exactly ``width`` values, checked row by row."""
        wrong = np.flatnonzero(self.counts[rows.start : rows.stop] != width)
        if len(wrong):
            k = rows.start + int(wrong[0])
            raise _fail(path, f"line {self.lines[k]}: expected {width} values for one {what}, found {self.counts[k]}"
                              + (self.cut_short(k) if self.counts[k] < width else ""))
        first = self.ends[rows.start] - self.counts[rows.start] if len(rows) else 0
        return _numbers(path, self.tokens[first : first + width * len(rows)], self.lines[rows.start : rows.stop], width)


def _numbers(path, tokens: list[bytes], lines, width: int) -> np.ndarray:
    """(len(lines), width) float64 from ``tokens``, or an error naming the line of a non-number."""
    try:
        return np.array(tokens, dtype=np.float64).reshape(len(lines), width)
    except ValueError:
        for k, token in enumerate(tokens):
            try:
                float(token)
            except ValueError:
                raise _fail(path, f"line {lines[k // width]}: not a number: {token[:40]!r}") from None
        raise


# ---------------------------------------------------------------------------------------- PLY


class _Property(NamedTuple):
    name: str
    type: str  # numpy type code of the value (of each item, for a list)
    count_type: str | None  # numpy type code of a list's length; None for a scalar


class _Element(NamedTuple):
    name: str
    count: int
    properties: list
    line: int  # header line of the element


def _ply_header(path, data: bytes):
    """(format, body offset, number of header lines, [_Element])."""
    if not data.startswith(b"ply"):
        raise _fail(path, "not a PLY file (it does not start with 'ply')")
    fmt, elements, offset, number = None, [], 0, 0
    while True:
        newline = data.find(b"\n", offset)
        if newline < 0:
            raise _fail(path, "malformed PLY header: no 'end_header' line")
        line, offset, number = data[offset:newline].decode("latin1").strip(), newline + 1, number + 1
        words = line.split()
        if number == 1:
            if line != "ply":
                raise _fail(path, f"malformed PLY header line 1: {line[:40]!r}")
            continue
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words == ["end_header"]:
            break
        bad = _fail(path, f"malformed PLY header line {number}: {line[:80]!r}")
        if words[0] == "format":
            if len(words) != 3 or words[1] not in _PLY_FORMATS or fmt is not None:
                raise bad
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not _is_count(words[2]):
                raise bad
            elements.append(_Element(words[1], int(words[2]), [], number))
        elif words[0] == "property" and elements:
            if words[1:2] == ["list"] and len(words) == 5 and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
                count_type, item_type = _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]
                if count_type[0] == "f":
                    raise bad
                prop = _Property(words[4], item_type, count_type)
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                prop = _Property(words[2], _PLY_TYPES[words[1]], None)
            else:
                raise bad
            if prop.name in (p.name for p in elements[-1].properties):
                raise _fail(path, f"malformed PLY header line {number}: property {prop.name!r} repeats")
            elements[-1].properties.append(prop)
        else:
            raise bad
    if fmt is None:
        raise _fail(path, "malformed PLY header: no 'format' line")
    return fmt, offset, number, elements


def _vertex_element(path, elements) -> tuple[int, np.dtype]:
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise _fail(path, "PLY file has no 'vertex' element")
    if names.count("vertex") > 1:
        raise _fail(path, "PLY file has more than one 'vertex' element")
    index = names.index("vertex")
    types = {p.name: p for p in elements[index].properties}
    if any(axis not in types or types[axis].count_type is not None for axis in "xyz"):
        raise _fail(path, f"PLY vertex element lacks scalar x, y, z properties (has {list(types)})")
    return index, _xyz_dtype(types[a].type for a in "xyz")


def _face_indices_problem(indices: np.ndarray, vertices: int) -> str | None:
    """Why a face's vertex indices do not fit ``vertices`` vertices (a misread body), or None."""
    if not len(indices):
        return None
    low, high = int(indices.min()), int(indices.max())
    if low < 0 or high >= vertices:
        return f"element 'face' refers to vertex {low if low < 0 else high}, but there are {vertices} vertices"
    return None


def _ply_ascii_element(path, element: _Element, text: _TextRows, rows: range, vertices: int) -> np.ndarray | None:
    """The (count, 3) x, y, z of the vertex element (None for other elements), every row checked."""
    props = element.properties
    xyz = [[p.name for p in props].index(a) for a in "xyz"] if element.name == "vertex" else None
    if all(p.count_type is None for p in props):
        table = text.floats(path, rows, len(props), f"'{element.name}' row")
        return None if xyz is None else table[:, xyz]
    scalars, indices = [], []  # the scalar values of every row; a face's vertex indices
    for k in rows:
        tokens, at = text.row(k), 0
        for prop in props:
            if prop.count_type is None:
                if at >= len(tokens):
                    raise _fail(path, f"line {text.lines[k]}: too few values for one '{element.name}' row"
                                      + text.cut_short(k))
                scalars.append(tokens[at])
                at += 1
                continue
            length = tokens[at].decode("latin1") if at < len(tokens) else ""
            if not _is_count(length) or at + 1 + int(length) > len(tokens):
                raise _fail(path, f"line {text.lines[k]}: list {prop.name!r} announces {length[:20]!r} values, "
                                  f"{max(len(tokens) - at - 1, 0)} follow" + text.cut_short(k))
            if element.name == "face" and prop.name in _PLY_FACE_LISTS:
                indices += tokens[at + 1 : at + 1 + int(length)]
            at += 1 + int(length)
        if at != len(tokens):
            raise _fail(path, f"line {text.lines[k]}: {len(tokens) - at} values more than one '{element.name}' row holds")
    if indices:
        try:
            values = np.array(indices, dtype=np.int64)
        except ValueError:
            raise _fail(path, f"element 'face' (header line {element.line}): vertex indices that are not integers") from None
        problem = _face_indices_problem(values, vertices)
        if problem:
            raise _fail(path, problem)
    if xyz is None:
        return None
    columns = [k for k, p in enumerate(props) if p.count_type is None]
    table = _numbers(path, scalars, text.lines[rows.start : rows.stop], len(columns))
    return table[:, [columns.index(c) for c in xyz]]


def _read_ply_ascii(path, data: bytes, offset: int, header_lines: int, elements, vertex: int, dtype) -> np.ndarray:
    text, used, points = _TextRows(path, data, offset, header_lines + 1), 0, None
    for k, element in enumerate(elements):
        rows = text.take(path, used, element.count, f"'{element.name}' rows")
        table = _ply_ascii_element(path, element, text, rows, elements[vertex].count)
        used += element.count
        if k == vertex:
            points = _narrowed(path, table, dtype, text.lines[rows.start : rows.stop])
    text.no_more_than(path, used, f"{used} element rows in all")
    return points


def _narrowed(path, table: np.ndarray, dtype: np.dtype, lines) -> np.ndarray:
    """ASCII values as the declared ``dtype``; a finite value beyond float32 is an error."""
    if dtype == np.float32:
        beyond = np.isfinite(table) & (np.abs(table) > np.finfo(np.float32).max)
        if beyond.any():
            row, column = np.argwhere(beyond)[0]
            raise _fail(path, f"line {lines[row]}: {table[row, column]:g} does not fit the declared float32")
    return np.ascontiguousarray(table, dtype=dtype)


def _bytes_at(path, data: bytes, offset: int, need: int, what: str) -> None:
    if len(data) - offset < need:
        raise _fail(path, f"truncated at byte {len(data)}: {what} need {need} bytes from byte {offset}, "
                          f"the file holds {max(len(data) - offset, 0)}")


def _gather(buffer: np.ndarray, starts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The values of ``dtype`` at the byte offsets ``starts`` of ``buffer`` (any alignment)."""
    index = starts[:, None] + np.arange(dtype.itemsize)
    return buffer[index].view(dtype).reshape(-1)


def _ply_binary_lists(path, data: bytes, offset: int, element: _Element, order: str):
    """Walk an element with list properties row by row: (offset after it, {property: start byte
    of each row's value or first item}, {property: each row's list length (1 for a scalar)})."""
    props, end = element.properties, len(data)
    starts = {p.name: [0] * element.count for p in props}
    lengths = {p.name: [1] * element.count for p in props}
    layout = [(p.name, np.dtype(p.type).itemsize,
               None if p.count_type is None else struct.Struct(order + np.dtype(p.count_type).char)) for p in props]
    at = offset
    for row in range(element.count):
        row_start = at
        for name, size, count in layout:
            if count is None:
                starts[name][row], at = at, at + size
                continue
            if at + count.size > end:
                at = end + 1
                break
            (length,) = count.unpack_from(data, at)
            if length < 0:
                raise _fail(path, f"byte {at}: list {name!r} of '{element.name}' row {row} has length {length}")
            starts[name][row], lengths[name][row] = at + count.size, length
            at += count.size + length * size
        if at > end:
            raise _fail(path, f"truncated at byte {end}: '{element.name}' row {row} of {element.count} "
                              f"(from byte {row_start}) runs past the end of the file")
    def as_array(table):
        return {k: np.array(v, np.int64) for k, v in table.items()}
    return at, as_array(starts), as_array(lengths)


def _ply_binary_uniform(data: bytes, offset: int, element: _Element, order: str):
    """Rows whose lists all have the length of the first row's, as one structured view, or None."""
    fields, at = [], offset
    for k, prop in enumerate(element.properties):
        if prop.count_type is None:
            fields.append((f"v{k}", order + prop.type))
            at += np.dtype(prop.type).itemsize
            continue
        count_dtype = np.dtype(order + prop.count_type)
        if at + count_dtype.itemsize > len(data):
            return None
        length = int(np.frombuffer(data, count_dtype, 1, at)[0])
        at += count_dtype.itemsize
        if length < 0 or at + length * np.dtype(prop.type).itemsize > len(data):
            return None  # the row by row walk says what is wrong
        fields += [(f"n{k}", count_dtype), (f"v{k}", order + prop.type, (length,))]
        at += length * np.dtype(prop.type).itemsize
    record = np.dtype(fields)
    if element.count * record.itemsize > len(data) - offset:
        return None
    table = np.frombuffer(data, record, element.count, offset)
    for k, prop in enumerate(element.properties):
        if prop.count_type is not None and (table[f"n{k}"] != record[f"v{k}"].shape[0]).any():
            return None
    return table, offset + element.count * record.itemsize


def _ply_binary_element(path, data: bytes, offset: int, element: _Element, order: str, vertices: int):
    """(offset after the element, (count, 3) x, y, z for the vertex element else None)."""
    props = element.properties
    if all(p.count_type is None for p in props):
        record = np.dtype([(p.name, order + p.type) for p in props])
        _bytes_at(path, data, offset, element.count * record.itemsize,
                  f"{element.count} '{element.name}' rows of {record.itemsize} bytes")
        table = np.frombuffer(data, record, element.count, offset)
        xyz = np.stack([table[a] for a in "xyz"], axis=1) if element.name == "vertex" else None
        return offset + element.count * record.itemsize, xyz
    # every row holds at least the scalars and the lengths: a bound before walking the rows
    least = sum(np.dtype(p.count_type or p.type).itemsize for p in props)
    _bytes_at(path, data, offset, element.count * least, f"{element.count} '{element.name}' rows of at least {least} bytes")
    uniform = _ply_binary_uniform(data, offset, element, order)
    if uniform is not None:
        table, end = uniform
        values = {p.name: table[f"v{k}"] for k, p in enumerate(props)}
    else:
        buffer = np.frombuffer(data, np.uint8)
        end, starts, lengths = _ply_binary_lists(path, data, offset, element, order)
        values = {}
        for p in props:
            dtype = np.dtype(order + p.type)
            if p.count_type is None:
                values[p.name] = _gather(buffer, starts[p.name], dtype)
            elif element.name == "face" and p.name in _PLY_FACE_LISTS:  # only these are looked at
                first = np.repeat(starts[p.name], lengths[p.name])
                rank = np.arange(len(first)) - np.repeat(np.cumsum(lengths[p.name]) - lengths[p.name], lengths[p.name])
                values[p.name] = _gather(buffer, first + rank * dtype.itemsize, dtype)
    for p in props:
        if p.count_type is not None and element.name == "face" and p.name in _PLY_FACE_LISTS:
            problem = _face_indices_problem(np.asarray(values[p.name]).reshape(-1), vertices)
            if problem:
                raise _fail(path, f"bytes {offset}-{end}: {problem}")
    xyz = np.stack([values[a] for a in "xyz"], axis=1) if element.name == "vertex" else None
    return end, xyz


def read_ply(path) -> np.ndarray:
    data = open(path, "rb").read()
    fmt, offset, header_lines, elements = _ply_header(path, data)
    vertex, out_dtype = _vertex_element(path, elements)
    if fmt == "ascii":
        return _read_ply_ascii(path, data, offset, header_lines, elements, vertex, out_dtype)
    else:
        order, points = _PLY_FORMATS[fmt], None
        for k, element in enumerate(elements):
            offset, xyz = _ply_binary_element(path, data, offset, element, order, elements[vertex].count)
            if k == vertex:
                points = xyz
        _check_trailing(path, data, offset, "elements")
    return np.ascontiguousarray(points, dtype=out_dtype)


def write_ply(path, points: np.ndarray) -> None:
    kind = "float" if points.dtype == np.float32 else "double"
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by gcnet\n"
        f"element vertex {len(points)}\n" + "".join(f"property {kind} {a}\n" for a in "xyz") + "end_header\n"
    )
    with _atomic.atomic_open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(points, dtype=points.dtype.newbyteorder("<")).tobytes())


# ---------------------------------------------------------------------------------------- PCD


def _pcd_header(path, data: bytes):
    """({KEY: values}, body offset, number of header lines)."""
    fields, offset = {}, 0
    for number in range(1, _PCD_MAX_HEADER_LINES + 1):
        newline = data.find(b"\n", offset)
        if newline < 0:
            break
        line, offset = data[offset:newline].decode("latin1").strip(), newline + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key.upper() not in _PCD_KEYS:
            raise _fail(path, f"not a PCD file (unexpected header line {number}: {line[:40]!r})")
        if key.upper() in fields:
            raise _fail(path, f"malformed PCD header line {number}: {key} repeats")
        fields[key.upper()] = values
        if key.upper() == "DATA":
            return fields, offset, number
    raise _fail(path, "not a PCD file (no DATA line in its header)")


class _PcdLayout(NamedTuple):
    names: list
    types: list  # numpy type codes, one per field
    counts: list
    points: int
    data: str  # ascii, binary or binary_compressed


def _pcd_layout(path, header) -> _PcdLayout:
    def numbers(key, default=None):
        words = header.get(key, default)
        if words is None:
            raise _fail(path, f"malformed PCD header: no {key} line")
        if not words or not all(_is_count(w) for w in words):
            raise _fail(path, f"malformed PCD header: {key} {' '.join(words)[:60]} (expected non-negative integers)")
        return [int(w) for w in words]

    names, kinds = header.get("FIELDS", []), header.get("TYPE", [])
    sizes = numbers("SIZE")
    counts = numbers("COUNT", ["1"] * len(names))
    width, height = numbers("WIDTH")[0], numbers("HEIGHT", ["1"])[0]
    n = numbers("POINTS", [str(width * height)])[0]
    data_kind = (header.get("DATA") or [""])[0].lower()
    if not names or not len(names) == len(sizes) == len(kinds) == len(counts):
        raise _fail(path, "malformed PCD header: FIELDS, SIZE, TYPE and COUNT disagree in length")
    if width * height != n:
        raise _fail(path, f"malformed PCD header: WIDTH {width} x HEIGHT {height} is not POINTS {n}")
    types = []
    for name, kind, size, count in zip(names, kinds, sizes, counts):
        code = {"F": "f", "I": "i", "U": "u"}.get(kind.upper())
        if code is None or size not in ((2, 4, 8) if code == "f" else (1, 2, 4, 8)) or count < 1:
            raise _fail(path, f"malformed PCD header: field {name!r} has TYPE {kind} SIZE {size} COUNT {count}")
        types.append(f"{code}{size}")
    for axis in "xyz":
        if names.count(axis) != 1 or counts[names.index(axis)] != 1:
            raise _fail(path, f"PCD file lacks a scalar {axis!r} field (FIELDS {' '.join(names)})")
    if data_kind not in ("ascii", "binary", "binary_compressed"):
        raise _fail(path, f"malformed PCD header: unknown DATA {data_kind!r}")
    return _PcdLayout(names, types, counts, n, data_kind)


def _lzf_decompress(path, data: bytes, start: int, stop: int, size: int) -> bytes:
    """LZF (liblzf's format: literal runs and back-references) of ``data[start:stop]``, which
    must decompress to exactly ``size`` bytes."""
    out, at = bytearray(), start
    while at < stop:
        ctrl, token = data[at], at
        at += 1
        if ctrl < 32:  # a run of ctrl + 1 literal bytes
            length = ctrl + 1
            if at + length > stop:
                raise _fail(path, f"byte {token}: LZF literal run of {length} bytes is cut off by the end of the data")
            out += data[at : at + length]
            at += length
        else:  # copy (ctrl >> 5) + 2 bytes (+ one more length byte when that is 7 + 2) from earlier output
            length = ctrl >> 5
            if length == 7:
                if at >= stop:
                    raise _fail(path, f"byte {token}: LZF back-reference cut off by the end of the data")
                length += data[at]
                at += 1
            if at >= stop:
                raise _fail(path, f"byte {token}: LZF back-reference cut off by the end of the data")
            distance = ((ctrl & 0x1F) << 8) + data[at] + 1
            at += 1
            length += 2
            source = len(out) - distance
            if source < 0:
                raise _fail(path, f"byte {token}: LZF back-reference reaches {-source} bytes before the start")
            if distance >= length:
                out += out[source : source + length]
            else:  # overlapping: the last `distance` bytes repeat
                out += (out[source:] * (length // distance + 1))[:length]
        if len(out) > size:
            raise _fail(path, f"byte {token}: the LZF data decompresses to more than the {size} bytes declared")
    if len(out) != size:
        raise _fail(path, f"truncated: the LZF data decompresses to {len(out)} bytes, {size} declared")
    return bytes(out)


def _read_pcd_compressed(path, data: bytes, offset: int, layout: _PcdLayout, record: int) -> dict:
    """{field index: (n,) values} from a binary_compressed body: two uint32 sizes, then LZF of
    the fields one after the other (all x, then all y, ...)."""
    _bytes_at(path, data, offset, 8, "the compressed and uncompressed sizes")
    compressed, uncompressed = (int(v) for v in np.frombuffer(data, "<u4", 2, offset))
    n = layout.points
    if uncompressed != n * record:
        raise _fail(path, f"byte {offset}: the body declares {uncompressed} uncompressed bytes, "
                          f"{n} points of {record} bytes are {n * record}")
    _bytes_at(path, data, offset + 8, compressed, "the compressed data")
    if uncompressed > _LZF_MAX_RATIO * compressed:
        raise _fail(path, f"byte {offset}: {compressed} bytes of LZF cannot hold the {uncompressed} bytes declared")
    _check_trailing(path, data, offset + 8 + compressed, "compressed data")
    body = _lzf_decompress(path, data, offset + 8, offset + 8 + compressed, uncompressed)
    columns, at = {}, 0
    for k, (kind, count) in enumerate(zip(layout.types, layout.counts)):
        if count == 1:
            columns[k] = np.frombuffer(body, "<" + kind, n, at)
        at += n * count * np.dtype(kind).itemsize
    return columns


def read_pcd(path) -> np.ndarray:
    data = open(path, "rb").read()
    header, offset, header_lines = _pcd_header(path, data)
    layout = _pcd_layout(path, header)
    axes = [layout.names.index(a) for a in "xyz"]
    out_dtype = _xyz_dtype(layout.types[k] for k in axes)
    n = layout.points
    record = sum(np.dtype(t).itemsize * c for t, c in zip(layout.types, layout.counts))
    if layout.data == "ascii":
        text = _TextRows(path, data, offset, header_lines + 1)
        table = text.floats(path, text.take(path, 0, n, "points"), sum(layout.counts), "point")
        text.no_more_than(path, n, f"{n} points")
        starts = np.cumsum([0, *layout.counts])
        return _narrowed(path, table[:, [starts[k] for k in axes]], out_dtype, text.lines)
    if layout.data == "binary_compressed":
        columns = _read_pcd_compressed(path, data, offset, layout, record)
        return _xyz_exactly(path, [columns[k] for k in axes], out_dtype)
    _bytes_at(path, data, offset, n * record, f"{n} points of {record} bytes")
    _check_trailing(path, data, offset + n * record, "points")
    # Field names may repeat (PCL pads with "_" fields), so the record uses positional names.
    fields = [(f"f{k}", "<" + t, (c,) if c > 1 else ()) for k, (t, c) in enumerate(zip(layout.types, layout.counts))]
    table = np.frombuffer(data, np.dtype(fields), n, offset)
    return _xyz_exactly(path, [table[f"f{k}"] for k in axes], out_dtype)


def _xyz_exactly(path, columns: list, dtype: np.dtype) -> np.ndarray:
    """(N, 3) ``dtype`` of the x, y, z columns, converted exactly: a 64-bit integer beyond 2**53
    in magnitude (which float64 would round) is refused, as gcnet refuses it in an array."""
    for column in columns:
        if column.dtype.kind in "iu" and column.dtype.itemsize == 8 and column.size:
            peak = max(-int(column.min()), int(column.max()))
            if peak > EXACT_INTEGER:
                raise _fail(path, f"an integer coordinate of magnitude {peak}, beyond the 2**53 up to which float64 "
                                  "holds every integer exactly")
    return np.ascontiguousarray(np.stack(columns, axis=1), dtype=dtype)


def read_pcd_viewpoint(path) -> np.ndarray | None:
    """The sensor's position in a PCD file's frame (VIEWPOINT's translation, as PCL's
    ``sensor_origin_``), or None where the header has no VIEWPOINT or the default one at the
    origin. Reads only the header."""
    with open(path, "rb") as stream:
        head = stream.read(1 << 16)
    header, _, _ = _pcd_header(path, head)
    words = header.get("VIEWPOINT")
    if words is None:
        return None
    try:
        values = np.array([float(w) for w in words], dtype=np.float64)
    except ValueError:
        values = np.zeros(0)
    if values.shape != (7,) or not np.isfinite(values).all():
        raise _fail(path, f"malformed PCD header: VIEWPOINT {' '.join(words)[:60]} (expected tx ty tz qw qx qy qz)")
    return values[:3] if values[:3].any() else None


def write_pcd(path, points: np.ndarray) -> None:
    size = points.dtype.itemsize
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
        f"SIZE {size} {size} {size}\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(points)}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA binary\n"
    )
    with _atomic.atomic_open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(points, dtype=points.dtype.newbyteorder("<")).tobytes())
