"""PLY point clouds: read (ASCII, binary little- and big-endian) and write (binary little-endian or ASCII).

Only the ``vertex`` element is returned; other elements (faces, edges) are skipped, so point-only files and meshes
both load. Columns are found by name from the header, in any order and of any PLY type.
"""
from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ._common import DataFormatError, PathLike, as_numpy, atomic_write

__all__ = ["PlyPointCloud", "read_ply", "write_ply"]

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class PlyPointCloud:
    """Vertices of a PLY file.

    Attributes:
        points: float32 [N, 3] (x, y, z).
        colors: uint8 [N, 3] from ``red, green, blue`` (or ``r, g, b``) when the file has them as ``uchar``;
            otherwise None (other colour types stay in ``properties``).
        properties: every vertex property by name (including x, y, z and the colours), as stored.
    """

    points: np.ndarray
    colors: Optional[np.ndarray] = None
    properties: Dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class _Element:
    name: str
    count: int
    props: List[Tuple[str, str, Optional[str]]]  # (name, value dtype, list-count dtype or None)


def _parse_header(path: Path, data: bytes) -> Tuple[str, List[_Element], int]:
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise DataFormatError(path, f"not a PLY file: it must start with 'ply', starts with {data[:10]!r}")
    end = data.find(b"end_header")
    if end < 0:
        raise DataFormatError(path, "PLY header has no 'end_header' line")
    body = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt, elements = None, []
    for no, raw in enumerate(data[:end].decode("ascii", errors="replace").splitlines()[1:], 2):
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in _FORMATS:
                raise DataFormatError(path, f"header line {no}: unknown format {raw.strip()!r} (expected one of "
                                            f"{list(_FORMATS)})")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise DataFormatError(path, f"header line {no}: expected 'element NAME COUNT', got {raw.strip()!r}")
            elements.append(_Element(tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise DataFormatError(path, f"header line {no}: property before any element")
            if len(tok) == 5 and tok[1] == "list" and tok[2] in _TYPES and tok[3] in _TYPES:
                elements[-1].props.append((tok[4], _TYPES[tok[3]], _TYPES[tok[2]]))
            elif len(tok) == 3 and tok[1] in _TYPES:
                elements[-1].props.append((tok[2], _TYPES[tok[1]], None))
            else:
                raise DataFormatError(path, f"header line {no}: bad property {raw.strip()!r}")
        else:
            raise DataFormatError(path, f"header line {no}: unknown keyword {tok[0]!r}")
    if fmt is None:
        raise DataFormatError(path, "PLY header has no 'format' line")
    return fmt, elements, body


def read_ply(path: PathLike) -> PlyPointCloud:
    """Read the vertices of a PLY file.

    Args:
        path: ``.ply`` file (ASCII, binary_little_endian or binary_big_endian).

    Returns:
        :class:`PlyPointCloud` (points float32 [N, 3], colors uint8 [N, 3] or None, all properties).

    Raises:
        DataFormatError: bad magic or header, no vertex element or no x/y/z, truncated data, or (ASCII) rows with
            the wrong number of values.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"read_ply: no such file: {path}")
    data = path.read_bytes()
    fmt, elements, pos = _parse_header(path, data)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise DataFormatError(path, f"no 'vertex' element (elements: {names})")
    vi = names.index("vertex")
    vertex = elements[vi]
    pnames = [p[0] for p in vertex.props]
    for c in ("x", "y", "z"):
        if c not in pnames:
            raise DataFormatError(path, f"vertex element has no '{c}' property (has {pnames})")
    if any(p[2] is not None for p in vertex.props):
        raise DataFormatError(path, "list properties in the vertex element are not supported")
    if fmt == "ascii":
        props = _read_ascii_vertices(path, data[pos:], elements, vi)
    else:
        props = _read_binary_vertices(path, data, pos, _FORMATS[fmt], elements, vi)
    points = np.stack([props[c].astype(np.float32) for c in ("x", "y", "z")], axis=1)
    colors = None
    for rgb in (("red", "green", "blue"), ("r", "g", "b")):
        if all(c in props for c in rgb) and all(props[c].dtype == np.uint8 for c in rgb):
            colors = np.stack([props[c] for c in rgb], axis=1)
            break
    return PlyPointCloud(points, colors, props)


def _skip_binary_element(path: Path, data: bytes, pos: int, bo: str, el: _Element) -> int:
    if all(p[2] is None for p in el.props):
        return pos + el.count * np.dtype([(n, bo + t) for n, t, _ in el.props]).itemsize
    for _ in range(el.count):  # rows with lists (faces) vary in size: walk them
        for _, t, ct in el.props:
            if ct is None:
                pos += np.dtype(t).itemsize
            else:
                if pos + np.dtype(ct).itemsize > len(data):
                    raise DataFormatError(path, f"truncated inside element '{el.name}'")
                n = int(np.frombuffer(data, bo + ct, 1, pos)[0])
                pos += np.dtype(ct).itemsize + n * np.dtype(t).itemsize
    return pos


def _read_binary_vertices(path: Path, data: bytes, pos: int, bo: str, elements: List[_Element],
                          vi: int) -> Dict[str, np.ndarray]:
    for el in elements[:vi]:
        pos = _skip_binary_element(path, data, pos, bo, el)
    v = elements[vi]
    dt = np.dtype([(n, bo + t) for n, t, _ in v.props])
    need = v.count * dt.itemsize
    if pos + need > len(data):
        raise DataFormatError(path, f"truncated: {v.count} vertices of {dt.itemsize} bytes need {need} bytes, "
                                    f"only {max(len(data) - pos, 0)} after the header")
    rec = np.frombuffer(data, dt, v.count, pos)
    return {n: rec[n].astype(rec[n].dtype.newbyteorder("=")) for n in dt.names}


def _read_ascii_vertices(path: Path, body: bytes, elements: List[_Element], vi: int) -> Dict[str, np.ndarray]:
    lines = body.decode("ascii", errors="replace").splitlines()
    start = sum(e.count for e in elements[:vi])  # one row per line in ASCII PLY
    v = elements[vi]
    rows = lines[start:start + v.count]
    if len(rows) < v.count:
        raise DataFormatError(path, f"truncated: header announces {v.count} vertices, the file has "
                                    f"{max(len(rows), 0)} vertex lines")
    k = len(v.props)
    tokens = [r.split() for r in rows]
    bad = next((i for i, t in enumerate(tokens) if len(t) != k), None)
    if bad is not None:
        raise DataFormatError(path, f"vertex {bad}: expected {k} values ({[p[0] for p in v.props]}), "
                                    f"got {len(tokens[bad])}: {rows[bad][:80]!r}")
    try:
        table = np.array(tokens, dtype=np.float64).reshape(v.count, k)
    except ValueError as e:
        raise DataFormatError(path, f"non-numeric vertex value ({e})") from e
    return {n: table[:, j].astype(t) for j, (n, t, _) in enumerate(v.props)}


def write_ply(path: PathLike, points, colors=None, properties: Optional[Dict[str, object]] = None, *,
              binary: bool = True) -> None:
    """Write a point cloud as PLY, atomically.

    Args:
        path: output ``.ply``.
        points: [N, 3] float (array or tensor), written as float32 x, y, z.
        colors: optional [N, 3] uint8, or float in [0, 1] (rounded to uchar), written as red, green, blue.
        properties: optional extra per-point scalars ``{name: [N]}`` (e.g. ``{"confidence": c}``), written as
            float32 (or as their own dtype when it is an integer type PLY has).
        binary: binary_little_endian (default) or ASCII.
    """
    pts = as_numpy(points, "points", "write_ply").astype(np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"write_ply: points must be [N, 3], got shape {pts.shape}")
    n = pts.shape[0]
    cols: List[Tuple[str, np.ndarray]] = [("x", pts[:, 0]), ("y", pts[:, 1]), ("z", pts[:, 2])]
    if colors is not None:
        c = as_numpy(colors, "colors", "write_ply")
        if c.shape != (n, 3):
            raise ValueError(f"write_ply: colors must be [N, 3] = [{n}, 3], got shape {c.shape}")
        if c.dtype != np.uint8:
            c = np.clip(np.rint(c.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        cols += [("red", c[:, 0]), ("green", c[:, 1]), ("blue", c[:, 2])]
    for name, val in (properties or {}).items():
        a = as_numpy(val, name, "write_ply").reshape(-1)
        if a.shape[0] != n:
            raise ValueError(f"write_ply: property {name!r} must have N = {n} values, got {a.shape[0]}")
        if a.dtype.kind not in "iu" or a.dtype.str[1:] not in _TYPES.values():
            a = a.astype(np.float32)
        cols.append((name, a))
    inverse = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
               "f4": "float", "f8": "double"}
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", "comment written by pointfusion",
              f"element vertex {n}"]
    header += [f"property {inverse[a.dtype.str[1:]]} {name}" for name, a in cols] + ["end_header"]
    out = io.BytesIO()
    out.write(("\n".join(header) + "\n").encode("ascii"))
    if binary:
        rec = np.empty(n, dtype=[(name, "<" + a.dtype.str[1:]) for name, a in cols])
        for name, a in cols:
            rec[name] = a
        out.write(rec.tobytes())
    else:
        fmts = ["%.9g" if a.dtype.kind == "f" else "%d" for _, a in cols]
        table = np.empty((n, len(cols)), dtype=object)
        for j, (_, a) in enumerate(cols):
            table[:, j] = a
        np.savetxt(out, table, fmt=fmts, delimiter=" ")
    with atomic_write(path) as f:
        f.write(out.getvalue())
