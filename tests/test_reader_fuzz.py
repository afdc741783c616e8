"""Seeded mutation fuzzing of every file reader: gcnet.io.read_points for each cloud format and
the pose / ground-truth readers.

Each case is a valid file built from known values (by numpy, the writers of tests/test_io.py,
or gcnet's own writers, whose round trip test_io.py checks against Open3D), and for every row
of what it holds, the byte ranges that row comes from. Each example mutates the file once:
truncation, 1-3 bit flips, a deleted or an inserted byte, or a header lie (a declared count or
size changed). The outcome must be a clear error from gcnet.errors, or else:

- the original data, exactly;
- for a bit flip / insertion / deletion: the same rows, of which only those whose bytes were
  touched differ (a flipped bit in a float's bytes is a different, valid float: no format
  without a checksum can tell);
- for a truncation of a format that declares no count (KITTI .bin, .xyz, the pose lists): a
  prefix of the rows;
- for a text file cut inside a value (a last line without a line break is read, as many
  writers omit it): the rows before it, and its row with that value as the digits left make;
- for .npy and pickles: the whole array byte-swapped (a flipped bit turns '<' into '>'), for
  pickles also in Fortran order (is_fortran is one bit), and
  for the pair list: no overlaps (a flip in the optional key's name), each with the rows
  touched by other flips free to differ;
- for a file cut to nothing where the format allows an empty file (.pts): no rows;
- for a header lie: nothing but an error.

GCNET_FUZZ_EXAMPLES sets the examples per case (default 30, a few seconds in all), e.g.
``GCNET_FUZZ_EXAMPLES=3000 pytest tests/test_reader_fuzz.py``; GCNET_FUZZ_SEED varies the seeds.
No reader calls Open3D, so nothing here needs a subprocess.
"""

from __future__ import annotations

import io as stdlib_io
import os
import pickle
import struct
import tempfile
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import pytest

from gcnet import io
from gcnet.data._pair_list import read_pair_list
from gcnet.errors import GCNetError
from test_io import ascii_pcd, compressed_pcd, mesh_faces, ply_mesh

EXAMPLES = int(os.environ.get("GCNET_FUZZ_EXAMPLES", "30"))
SEED = int(os.environ.get("GCNET_FUZZ_SEED", "0"))


class Case(NamedTuple):
    name: str  # file name (its extension picks the reader)
    data: bytes
    expected: list  # items(what the reader returns for data)
    rows: list  # rows[k]: the (start, end) byte ranges of expected[k]
    read: Callable = io.read_points
    lies: tuple = ()  # (old bytes, new bytes): header lies, each must be an error
    prefix_ok: bool = False  # no declared count: a cut at a row boundary is a shorter, valid file
    alternatives: tuple = ()  # other valid readings a flip can lead to (the byte order, an optional key)
    empty_ok: bool = False  # an empty file is a valid one
    text: bool = False  # text rows: a cut inside the last value of a whole row is a valid file


def items(result) -> list:
    """What a reader returned, as a list of comparable rows (bytes keep every bit)."""
    if isinstance(result, np.ndarray) and result.ndim == 2 and result.shape[1] == 3:  # a cloud
        return [(result.dtype.str, row.tobytes()) for row in result]
    if isinstance(result, np.ndarray):  # poses (K, 4, 4) or one (4, 4)
        return [T.tobytes() for T in result.reshape(-1, 4, 4)]
    if hasattr(result, "T_tgt_src"):  # a pair list
        return [(s, t, T.tobytes(), o) for s, t, T, o in zip(result.src, result.tgt, result.T_tgt_src, result.overlap)]
    return [tuple(v.tobytes() if isinstance(v, np.ndarray) else v for v in entry) for entry in result]


def _swapped(points: np.ndarray) -> list:
    return items(points.view(points.dtype.newbyteorder()).astype(points.dtype))


def _fortran(points: np.ndarray) -> list:
    # a pickled array's is_fortran flag is one bit (NEWFALSE 0x89 / NEWTRUE 0x88)
    return items(np.ascontiguousarray(np.frombuffer(points.tobytes(), points.dtype).reshape(points.shape, order="F")))


def _each(data: bytes, pieces: list) -> list:
    """The (start, end) range of each of ``pieces``, found in order in ``data``."""
    ranges, at = [], 0
    for piece in pieces:
        start = data.index(piece, at)
        ranges.append((start, start + len(piece)))
        at = start + len(piece)
    return ranges


def _line_rows(data: bytes, first_line: int, lines_per_row: int = 1) -> list:
    """Ranges of rows of ``lines_per_row`` lines each, from line ``first_line`` (0-based) on."""
    starts = [0] + [k + 1 for k, b in enumerate(data) if b == 10]
    starts = starts[first_line:]
    return [[(starts[k], starts[k + lines_per_row] if k + lines_per_row < len(starts) else len(data))]
            for k in range(0, len(starts) - 1, lines_per_row)]


def _count_lies(data: bytes, *keys: bytes) -> tuple:
    """Header lies: each "KEY n" of ``keys`` changed to n - 1, n + 1, 0, 2**32 - 1 and 10**12."""
    lies = []
    for key in keys:
        start = data.index(key) + len(key)
        end = data.index(b"\n", start)
        n = int(data[start:end].split()[0])
        old = data[data.index(key) : end]
        lies += [(old, key + str(v).encode()) for v in (n - 1, n + 1, 0, 2**32 - 1, 10**12) if v >= 0 and v != n]
    return tuple(lies)


def _points(n: int, dtype, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-3, 3, (n, 3)).astype(dtype)


def _written(tmp_path, name: str, points) -> bytes:
    io.write_points(tmp_path / name, points)
    return (tmp_path / name).read_bytes()


# --------------------------------------------------------------------------------- the cases


def cloud_cases(tmp_path) -> list[Case]:
    cases = []
    for dtype in (np.float32, np.float64):
        points = _points(30, dtype, 1)
        rb = 3 * points.dtype.itemsize
        data = _written(tmp_path, "w.ply", points)
        start = data.index(b"end_header\n") + 11
        kind = b"float" if dtype == np.float32 else b"double"
        other = b"double" if dtype == np.float32 else b"float"
        cases.append(Case(f"ours-{np.dtype(dtype).name}.ply", data, items(points),
                          [[(start + k * rb, start + (k + 1) * rb)] for k in range(30)],
                          lies=_count_lies(data, b"element vertex ")
                          + ((b"property " + kind + b" y", b"property " + other + b" y"),)))
        data = _written(tmp_path, "w.pcd", points)
        start = data.index(b"DATA binary\n") + 12
        size = str(points.dtype.itemsize).encode()
        cases.append(Case(f"ours-{np.dtype(dtype).name}.pcd", data, items(points),
                          [[(start + k * rb, start + (k + 1) * rb)] for k in range(30)],
                          lies=_count_lies(data, b"POINTS ") + ((b"SIZE " + size, b"SIZE 2"), (b"COUNT 1 1", b"COUNT 1 2"))))
    rng = np.random.default_rng(2)
    points = _points(25, np.float32, 3)
    for label, layout, mixed in [("le-triangles", dict(fmt="binary_little_endian"), False),
                                 ("be-mixed", dict(fmt="binary_big_endian"), True),
                                 ("le-int-counts", dict(fmt="binary_little_endian", count_type="int"), True),
                                 ("ascii", dict(fmt="ascii"), True),
                                 ("ascii-faces-first", dict(fmt="ascii", faces_first=True), False)]:
        built = ply_mesh(points, mesh_faces(25, 12, rng, mixed), **layout)
        lies = _count_lies(built.data, b"element vertex ", b"element face ")
        if layout["fmt"] != "ascii":
            counts = f"list {layout.get('count_type', 'uchar')} int".encode()
            wider = b"list ushort int" if b"uchar" in counts else b"list uchar int"
            lies += ((counts, wider), (counts, counts.replace(b" int", b" short")),
                     (b"property float nx", b"property double nx"))
        else:
            lies += ((b"property uchar red\n", b"property uchar red\nproperty uchar green\n"),)
        cases.append(Case(f"mesh-{label}.ply", built.data, items(points), built.rows, lies=lies,
                          text=layout["fmt"] == "ascii"))
    ascii_points = _points(20, np.float64, 4)
    built = ascii_pcd(ascii_points)
    cases.append(Case("ascii.pcd", built.data, items(ascii_points), built.rows, text=True,
                      lies=_count_lies(built.data, b"POINTS ") + ((b"COUNT 1 1 1 1", b"COUNT 1 1 1 2"),)))
    built = compressed_pcd(points)
    sizes = built.data.index(b"DATA binary_compressed\n") + 23
    compressed_size = built.data[sizes : sizes + 4]
    cases.append(Case("compressed.pcd", built.data, items(points), built.rows,
                      lies=_count_lies(built.data, b"POINTS ")
                      + ((b"DATA binary_compressed\n" + compressed_size,
                          b"DATA binary_compressed\n" + (int.from_bytes(compressed_size, "little") - 1).to_bytes(4, "little")),)))
    data = _written(tmp_path, "w.xyz", ascii_points)
    cases.append(Case("ours.xyz", data, items(ascii_points), _line_rows(data, 0), prefix_ok=True, text=True))
    for name in ("spreadsheet.csv", "commas.txt"):  # comma-separated, as spreadsheets write them
        text = "".join(f"{x!r},{y!r},{z!r}\n" for x, y, z in ascii_points.tolist()).encode()
        cases.append(Case(name, text, items(ascii_points), _line_rows(text, 0), prefix_ok=True, text=True))
    text = f"{len(ascii_points)}\n" + "".join(f"{x!r} {y!r} {z!r} 0.5\n" for x, y, z in ascii_points.tolist())
    cases.append(Case("count.pts", text.encode(), items(ascii_points), _line_rows(text.encode(), 1), empty_ok=True,
                      text=True,
                      lies=((f"{len(ascii_points)}\n".encode(), f"{len(ascii_points) + 1}\n".encode()),)))
    for dtype in (np.float32, np.float64):
        points = _points(30, dtype, 5)
        buffer = stdlib_io.BytesIO()
        np.save(buffer, points)
        data = buffer.getvalue()
        start, rb = len(data) - points.nbytes, 3 * points.dtype.itemsize
        cases.append(Case(f"numpy-{np.dtype(dtype).name}.npy", data, items(points),
                          [[(start + k * rb, start + (k + 1) * rb)] for k in range(30)],
                          lies=((b"(30, 3)", b"(31, 3)"), (b"(30, 3)", b"(29, 3)"), (b"(30, 3)", b"(1000000000000, 3)"),
                                (b"<f", b"<c")), alternatives=(_swapped(points),)))
    points = _points(30, np.float64, 6)
    for label, save in [("stored", np.savez), ("deflated", np.savez_compressed)]:
        buffer = stdlib_io.BytesIO()
        save(buffer, points=points)  # one member: with several, a flipped name picks another (as documented)
        # CRC: any change is an error
        cases.append(Case(f"{label}.npz", buffer.getvalue(), items(points), [[] for _ in range(30)]))
    scan = np.random.default_rng(7).normal(size=(30, 4)).astype("<f4")
    cases.append(Case("000000.bin", scan.tobytes(), items(np.ascontiguousarray(scan[:, :3])),
                      [[(16 * k, 16 * k + 16)] for k in range(30)], prefix_ok=True))
    cases += pickle_cases()
    return cases


def _pickled_rows(payload: bytes, points: np.ndarray) -> list:
    """Byte ranges of each row of ``points`` in a pickle: raw bytes (protocol >= 3) or, in
    protocol 2, a latin-1 string written as UTF-8 (bytes >= 0x80 take two)."""
    raw, rb = points.tobytes(), 3 * points.dtype.itemsize
    if raw in payload:
        start = payload.index(raw)
        return [[(start + k * rb, start + (k + 1) * rb)] for k in range(len(points))]
    start = payload.index(raw.decode("latin1").encode("utf8"))
    offsets = start + np.concatenate([[0], np.cumsum([2 if b >= 0x80 else 1 for b in raw])])
    return [[(int(offsets[k * rb]), int(offsets[(k + 1) * rb]))] for k in range(len(points))]


def pickle_cases() -> list[Case]:
    cases = []
    points = _points(30, np.float64, 8)
    shape_lie = ((b"K\x1eK\x03\x86", b"K\x1fK\x03\x86"), (b"K\x1eK\x03\x86", b"K\x1dK\x03\x86"))
    for protocol in (2, 5):
        payload = pickle.dumps(points, protocol=protocol)
        cases.append(Case(f"protocol{protocol}.pth", payload, items(points), _pickled_rows(payload, points),
                          lies=shape_lie, alternatives=(_swapped(points), _fortran(points))))
    payload = pickle.dumps({"overlap": 0.5, "points": points, "name": "cloud_bin_0"}, protocol=4)
    cases.append(Case("dict.pth", payload, items(points), _pickled_rows(payload, points), lies=shape_lie,
                      alternatives=(_swapped(points), _fortran(points))))
    header = pickle.dumps(0x1950A86A20F9469CFC6C, protocol=2) + pickle.dumps(1001, protocol=2)
    header += pickle.dumps({"protocol_version": 1001, "little_endian": True, "type_sizes": {"int": 4}}, protocol=2)
    payload = header + pickle.dumps(points, protocol=2) + pickle.dumps([], protocol=2)  # then the (no) storage keys
    cases.append(Case("torch-legacy.pth", payload, items(points), _pickled_rows(payload, points), lies=shape_lie,
                      alternatives=(_swapped(points), _fortran(points))))
    return cases


def _rigid(seed: int, scale: float = 5.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                 [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                 [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = rng.uniform(-scale, scale, 3)
    return T


def pose_cases(tmp_path) -> list[Case]:
    cases = []
    T = _rigid(0)
    io.write_pose(tmp_path / "T.txt", T)
    data = (tmp_path / "T.txt").read_bytes()
    cases.append(Case("T_target_source.txt", data, items(T), [[(0, len(data))]], read=io.read_pose))
    log = [(0, 1, 5, _rigid(1)), (0, 3, 5, _rigid(2)), (2, 4, 5, _rigid(3))]
    io.write_gt_log(tmp_path / "gt.log", log)
    data = (tmp_path / "gt.log").read_bytes()
    cases.append(Case("gt.log", data, items(io.read_gt_log(tmp_path / "gt.log")), _line_rows(data, 0, 5),
                      read=io.read_gt_log, prefix_ok=True))
    rng = np.random.default_rng(4)
    info = [(i, j, n, (A := rng.normal(size=(6, 6))) @ A.T) for i, j, n, _ in log[:2]]
    io.write_gt_info(tmp_path / "gt.info", info)
    data = (tmp_path / "gt.info").read_bytes()
    cases.append(Case("gt.info", data, items(io.read_gt_info(tmp_path / "gt.info")), _line_rows(data, 0, 7),
                      read=io.read_gt_info, prefix_ok=True))
    data = b"".join(f"{i},{j},{rng.uniform():.4f}\n".encode() for i in range(4) for j in range(i + 1, 5))
    (tmp_path / "gt_overlap.log").write_bytes(data)
    cases.append(Case("gt_overlap.log", data, items(io.read_gt_overlap(tmp_path / "gt_overlap.log")),
                      _line_rows(data, 0), read=io.read_gt_overlap, prefix_ok=True))
    poses = np.stack([_rigid(10 + k, 100.0) for k in range(6)])
    data = b"".join((" ".join(repr(float(v)) for v in P[:3].ravel()) + "\n").encode() for P in poses)
    cases.append(Case("poses.txt", data, items(poses), _line_rows(data, 0), read=io.read_kitti_poses, prefix_ok=True))
    Tr = _rigid(20, 1.0)
    lines = [f"P{k}: " + " ".join(repr(float(v)) for v in rng.normal(size=12)) + "\n" for k in range(4)]
    tr_line = "Tr: " + " ".join(repr(float(v)) for v in Tr[:3].ravel()) + "\n"
    data = ("".join(lines) + tr_line).encode()
    cases.append(Case("calib.txt", data, items(Tr), [[(len(data) - len(tr_line), len(data))]],
                      read=io.read_kitti_calibration))
    cases.append(pair_list_case())
    return cases


def pair_list_case() -> Case:
    Ts = [_rigid(30 + k) for k in range(3)]
    value = {"src": [f"test/s/cloud_bin_{k}.pth" for k in range(3)], "tgt": [f"test/s/cloud_bin_{k + 10}.pth" for k in range(3)],
             "rot": [T[:3, :3].copy() for T in Ts], "trans": [T[:3, 3:4].copy() for T in Ts], "overlap": [0.25, 0.5, 0.75]}
    payload = pickle.dumps(value, protocol=4)
    rows = [[] for _ in Ts]
    for key in ("src", "tgt"):
        for k, r in enumerate(_each(payload, [s.encode() for s in value[key]])):
            rows[k].append(r)
    for key in ("rot", "trans"):
        for k, r in enumerate(_each(payload, [a.tobytes() for a in value[key]])):
            rows[k].append(r)
    for k, r in enumerate(_each(payload, [struct.pack(">d", o) for o in value["overlap"]])):
        rows[k].append(r)
    expected = [(s, t, T.tobytes(), o) for s, t, T, o in zip(value["src"], value["tgt"], Ts, value["overlap"])]
    no_overlap = [(s, t, T, None) for s, t, T, _ in expected]
    return Case("3DMatch.pkl", payload, expected, rows, read=read_pair_list, alternatives=(no_overlap,))


# ------------------------------------------------------------------------------- the fuzzing


def mutate(case: Case, rng) -> tuple[str, bytes, set]:
    """(kind, mutated bytes, touched byte positions)."""
    data = case.data
    kinds = ["truncate", "flip", "flip", "delete", "insert"] + (["lie"] * 2 if case.lies else [])
    kind = kinds[rng.integers(len(kinds))]
    if kind == "truncate":
        cut = int(rng.integers(0, len(data)))
        return kind, data[:cut], set(range(cut, len(data)))
    if kind == "lie":
        old, new = case.lies[rng.integers(len(case.lies))]
        assert old in data, (case.name, old)
        return kind, data.replace(old, new, 1), set()
    position = int(rng.integers(0, len(data)))
    if kind == "delete":
        return kind, data[:position] + data[position + 1 :], {position}
    if kind == "insert":
        return kind, data[:position] + bytes([rng.integers(256)]) + data[position:], {position}
    mutated, touched = bytearray(data), set()
    for _ in range(int(rng.integers(1, 4))):
        position = int(rng.integers(0, len(data)))
        mutated[position] ^= 1 << int(rng.integers(8))
        touched.add(position)
    return kind, bytes(mutated), touched


def verdict(case: Case, kind: str, touched: set, outcome) -> str | None:
    """Why ``outcome`` (an exception or what was read) is not acceptable, or None."""
    if isinstance(outcome, BaseException):
        return None if isinstance(outcome, GCNetError) else f"{type(outcome).__name__}: {outcome}"
    got = items(outcome)
    if got == case.expected:
        return None
    if kind == "lie":
        return "a header lie was read without an error"
    if kind == "truncate":
        if (case.prefix_ok and got == case.expected[: len(got)]) or (case.empty_ok and not got):
            return None
        if case.text and _cut_in_last_value(case, got, min(touched, default=len(case.data))):
            return None
        return f"a truncated file gave {len(got)} rows of {len(case.expected)}, not a prefix"
    if len(got) != len(case.expected):
        return f"{len(got)} rows instead of {len(case.expected)}"
    allowed = {k for k, ranges in enumerate(case.rows) for a, b in ranges if any(a <= p < b for p in touched)}
    changed = set(range(len(got)))
    for base in (case.expected, *(case.alternatives if kind == "flip" else ())):
        changed = min(changed, {k for k, (g, e) in enumerate(zip(got, base)) if g != e}, key=lambda c: len(c - allowed))
    return None if changed <= allowed else f"rows {sorted(changed - allowed)[:5]} changed, untouched by the mutation"


def _cut_in_last_value(case: Case, got: list, cut: int) -> bool:
    """A text file cut inside a value with no line break after it is read (writers omit the
    final one): it is right when the rows before the cut's row are the expected ones (all of
    them, for a format that declares a count) and the cut row differs from its expected row only
    in one value, the number the cut token's text reads as."""
    k = len(got) - 1
    if k < 0 or (not case.prefix_ok and len(got) != len(case.expected)) or got[:k] != case.expected[:k]:
        return False
    if not any(a < cut <= b for a, b in case.rows[k]):
        return False
    words = case.data[:cut].replace(b",", b" ").split()
    (kind, row), (expected_kind, expected_row) = got[k], case.expected[k]
    values, wanted = np.frombuffer(row, kind), np.frombuffer(expected_row, expected_kind)
    differ = np.flatnonzero(values != wanted)
    return kind == expected_kind and (len(differ) == 0 or (len(differ) == 1 and words
                                                            and values[differ[0]] == np.array(float(words[-1]), kind)))


def fuzz(case: Case, path, index: int) -> list[str]:
    path.write_bytes(case.data)
    assert items(case.read(path)) == case.expected, f"{case.name}: the unmutated file does not read back"
    failures = []
    for example in range(EXAMPLES):
        rng = np.random.default_rng([SEED, index, example])
        kind, data, touched = mutate(case, rng)
        path.write_bytes(data)
        try:
            outcome = case.read(path)
        except Exception as exc:  # the point: what escapes, and is it a gcnet error
            outcome = exc
        problem = verdict(case, kind, touched, outcome)
        if problem:
            failures.append(f"{case.name} seed [{SEED}, {index}, {example}] {kind} at {sorted(touched)[:3]}: {problem}")
    return failures


def _build_cases() -> list[Case]:
    with tempfile.TemporaryDirectory() as folder:  # gcnet's writers want a path; the bytes are kept
        return cloud_cases(Path(folder)) + pose_cases(Path(folder))


CASES = _build_cases()


def test_every_reader_has_a_case():
    assert len({c.name for c in CASES}) == len(CASES)
    extensions = {os.path.splitext(c.name)[1] for c in CASES if c.read is io.read_points}
    assert extensions == set(io._READERS)  # every extension read_points knows
    readers = {c.read for c in CASES}
    assert {io.read_pose, io.read_gt_log, io.read_gt_info, io.read_gt_overlap, io.read_kitti_poses,
            io.read_kitti_calibration, read_pair_list} <= readers


@pytest.mark.parametrize("index", range(len(CASES)), ids=[c.name for c in CASES])
def test_mutated_files_read_exactly_or_fail_clearly(tmp_path, index):
    case = CASES[index]
    failures = fuzz(case, tmp_path / case.name, index)
    assert not failures, f"{len(failures)} of {EXAMPLES} mutations:\n" + "\n".join(failures[:10])


def test_the_oracle_catches_a_reader_that_returns_garbage():
    # the verdicts can fail: a reader that ignores truncation, or shifts rows, is caught
    case = next(c for c in CASES if c.name == "ours-float32.ply")
    shifted = np.roll(np.frombuffer(b"".join(r for _, r in case.expected), np.float32).reshape(-1, 3), 1, axis=0)
    assert verdict(case, "flip", {case.rows[0][0][0]}, shifted) is not None
    assert verdict(case, "truncate", set(), shifted[:10]) is not None
    assert verdict(case, "lie", set(), shifted) is not None
    assert verdict(case, "flip", set(), ValueError("not ours")) is not None
    one_row = np.frombuffer(b"".join(r for _, r in case.expected), np.float32).reshape(-1, 3).copy()
    one_row[4, 1] += 1
    assert verdict(case, "flip", {case.rows[4][0][0] + 5}, one_row) is None
    assert verdict(case, "flip", {case.rows[3][0][0]}, one_row) is not None


def test_the_oracle_takes_a_cut_last_value_only_as_the_number_left():
    # a text file cut inside a value reads that row with the value's remaining digits, no other
    case = next(c for c in CASES if c.name == "ours.xyz")
    points = np.frombuffer(b"".join(r for _, r in case.expected), np.float64).reshape(-1, 3)
    cut = case.rows[5][0][1] - 4  # inside row 5's z, before its line break
    touched = set(range(cut, len(case.data)))
    read = points[:6].copy()
    read[5, 2] = float(case.data[:cut].split()[-1])
    assert read[5, 2] != points[5, 2]
    assert verdict(case, "truncate", touched, read) is None
    wrong = read.copy()
    wrong[5, 2] = np.nextafter(read[5, 2], np.inf)
    assert verdict(case, "truncate", touched, wrong) is not None
    wrong = read.copy()
    wrong[5, 0] += 1  # a value before the cut
    assert verdict(case, "truncate", touched, wrong) is not None
    assert verdict(case, "truncate", set(range(case.rows[5][0][0], len(case.data))), read) is not None  # cut elsewhere
