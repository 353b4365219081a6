"""Scene objects of the simulated cell and the obstacles near the tissue (thesis 3.2, 3.4.3).

The collision check of the thesis tests the robots' boxes against each other
and against objects of the working space; this module holds those objects:
boxes, spheres, cylinders, cones and triangle meshes, each with its pose in the
basis frame 0, and the narrow phase of one object against a batch of boxes
(:func:`overlaps_obbs`), in NumPy. Meshes come from STL (ASCII or binary) or
Wavefront OBJ files (:func:`load_mesh`).

Exactness of :func:`overlaps_obbs` (every test counts touching within
:data:`~shared.collision.obb.OVERLAP_TOL` as a collision):

* **Box**: exact (the separating-axis test of :mod:`~shared.collision.obb`).
* **Sphere**: exact (distance from the centre to the closest point of the box).
* **Cylinder, Cone**: conservative; the test is against the object's bounding
  box ``(r, r, h/2)`` in its own frame, so it reports every true collision and
  some near misses (at most the corners of the square around the disc).
* **Mesh**: conservative; the test is against the box around the vertices in
  the mesh's own frame (:func:`bounding_obb`). A mesh is a solid here, so a box
  inside a closed mesh collides (python-fcl treats a mesh as a surface only).

Geometry conventions: a cylinder or cone has its axis along local z and is
centred on its frame origin; the cone's base disc lies at ``z = -h/2`` and its
apex at ``z = +h/2`` (the convention of python-fcl, checked in the tests).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.collision.obb import OVERLAP_TOL, BoolArray, FloatArray, OBBs, obb_overlap
from shared.errors import ConfigError, InvalidInput
from shared.kinematics.transforms import as_points, as_transform, matrix_from_euler_zyx, transform_from

IntArray = NDArray[np.int64]


def _positive(x: Any, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a number, got {x!r}", field=name) from exc
    if not np.isfinite(v) or v <= 0.0:
        raise InvalidInput(f"{name} must be positive and finite, got {x!r}", field=name)
    return v


def _pose(T: ArrayLike, name: str) -> FloatArray:
    A = as_transform(T, name)
    if A.shape != (4, 4):
        raise InvalidInput(f"Expected {name} with shape (4, 4), got {A.shape}", field=name)
    return A


def _name(name: Any) -> str:
    if not isinstance(name, str) or not name:
        raise InvalidInput(f"name must be a non-empty string, got {name!r}", field="name")
    return name


@dataclass(frozen=True, eq=False)
class Box:
    """A box: pose ``T_0`` (4, 4) of its centre frame, full extents ``size`` (3,) along its axes, m."""

    name: str
    T_0: FloatArray
    size: FloatArray

    def __post_init__(self) -> None:
        _name(self.name)
        object.__setattr__(self, "T_0", _pose(self.T_0, "T_0"))
        size = as_points(self.size, "size")
        if size.shape != (3,):
            raise InvalidInput(f"Expected size with shape (3,), got {size.shape}", field="size")
        if np.any(size <= 0.0):
            raise InvalidInput(f"size must be positive, got {size.tolist()}", field="size")
        object.__setattr__(self, "size", size)


@dataclass(frozen=True, eq=False)
class Sphere:
    """A sphere: ``centre`` (3,) in frame 0 and ``radius``, m."""

    name: str
    centre: FloatArray
    radius: float

    def __post_init__(self) -> None:
        _name(self.name)
        c = as_points(self.centre, "centre")
        if c.shape != (3,):
            raise InvalidInput(f"Expected centre with shape (3,), got {c.shape}", field="centre")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "radius", _positive(self.radius, "radius"))


@dataclass(frozen=True, eq=False)
class _AxialSolid:
    """A solid of revolution about local z, centred on its frame: pose ``T_0`` (4, 4), ``radius``, ``height``, m."""

    name: str
    T_0: FloatArray
    radius: float
    height: float

    def __post_init__(self) -> None:
        _name(self.name)
        object.__setattr__(self, "T_0", _pose(self.T_0, "T_0"))
        object.__setattr__(self, "radius", _positive(self.radius, "radius"))
        object.__setattr__(self, "height", _positive(self.height, "height"))


@dataclass(frozen=True, eq=False)
class Cylinder(_AxialSolid):
    """A cylinder along local z, centred on its frame: pose ``T_0`` (4, 4), ``radius``, ``height``, m."""


@dataclass(frozen=True, eq=False)
class Cone(_AxialSolid):
    """A cone along local z: base disc of ``radius`` at ``z = -height/2``, apex at ``+height/2``; m."""


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: pose ``T_0`` (4, 4), ``vertices`` (V, 3) in the mesh frame, m; ``faces`` (F, 3) indices."""

    name: str
    T_0: FloatArray
    vertices: FloatArray
    faces: IntArray

    def __post_init__(self) -> None:
        _name(self.name)
        object.__setattr__(self, "T_0", _pose(self.T_0, "T_0"))
        v = as_points(self.vertices, "vertices")
        if v.ndim != 2 or v.shape[0] == 0:
            raise InvalidInput(f"Expected vertices with shape (V, 3), V >= 1, got {v.shape}", field="vertices")
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
            raise InvalidInput(f"Expected faces with shape (F, 3), F >= 1, got {f.shape}", field="faces")
        if f.dtype.kind not in "iu":
            raise InvalidInput(f"faces must be integer indices, got dtype {f.dtype}", field="faces")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise InvalidInput(f"faces index vertices outside 0..{v.shape[0] - 1}", field="faces")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f.astype(np.int64))


SceneObject = Box | Sphere | Cylinder | Cone | Mesh


# --------------------------------------------------------------------------- bounding boxes and narrow phase


def bounding_obb(obj: SceneObject) -> OBBs:
    """A box (batch shape ``()``) that contains ``obj``: exact for a Box, the object-frame box otherwise."""
    if isinstance(obj, Box):
        return OBBs.trusted(obj.T_0[:3, 3].copy(), obj.T_0[:3, :3].copy(), 0.5 * obj.size)
    if isinstance(obj, Sphere):
        return OBBs.trusted(obj.centre.copy(), np.eye(3), np.full(3, obj.radius))
    if isinstance(obj, (Cylinder, Cone)):
        half = np.array([obj.radius, obj.radius, 0.5 * obj.height])
        return OBBs.trusted(obj.T_0[:3, 3].copy(), obj.T_0[:3, :3].copy(), half)
    if isinstance(obj, Mesh):
        lo, hi = obj.vertices.min(axis=0), obj.vertices.max(axis=0)
        return OBBs.from_local_aabb(lo, hi, obj.T_0)
    raise InvalidInput(f"Expected a scene object, got {type(obj).__name__}", field="obj")


def overlaps_obbs(obj: SceneObject, boxes: OBBs, *, tol: float = OVERLAP_TOL) -> BoolArray:
    """Whether ``obj`` collides with each of ``boxes`` (batch shape ``(...)``); returns ``(...)`` bool.

    Exact for Box and Sphere, conservative for Cylinder, Cone and Mesh (see the module docstring).
    """
    if not isinstance(boxes, OBBs):
        raise InvalidInput(f"Expected boxes as OBBs, got {type(boxes).__name__}", field="boxes")
    if isinstance(obj, Sphere):
        return _sphere_overlaps(obj, boxes, tol)
    return obb_overlap(bounding_obb(obj), boxes, tol=tol)


def _sphere_overlaps(s: Sphere, boxes: OBBs, tol: float) -> BoolArray:
    # Closest point of each box to the centre: clamp the centre, in box coordinates, to the box.
    local = np.einsum("...ji,...j->...i", boxes.R, s.centre - boxes.centre)
    d = local - np.clip(local, -boxes.half, boxes.half)
    r = s.radius + tol
    out: BoolArray = np.einsum("...i,...i->...", d, d) <= r * r
    return out


# --------------------------------------------------------------------------- mesh files


def load_mesh(path: str | Path, *, name: str | None = None, T_0: ArrayLike | None = None, scale: float = 1.0) -> Mesh:
    """Read a mesh from an STL (ASCII or binary) or Wavefront OBJ file.

    Coordinates in the file are multiplied by ``scale`` to give metres (``scale=1e-3`` for a CAD file in mm).
    Identical vertices of an STL triangle soup are merged. Raises :class:`InvalidInput` naming the file (and
    the line, for text files) when the file is malformed.
    """
    p = Path(path)
    k = _positive(scale, "scale")
    if not p.is_file():
        raise InvalidInput(f"{p}: no such mesh file", field="path")
    suffix = p.suffix.lower()
    data = p.read_bytes()
    if suffix == ".stl":
        vertices, faces = _read_stl(data, p)
    elif suffix == ".obj":
        vertices, faces = _read_obj(data, p)
    else:
        raise InvalidInput(f"{p}: unknown mesh format {suffix!r} (expected .stl or .obj)", field="path")
    return Mesh(
        name=name if name is not None else p.stem,
        T_0=np.eye(4) if T_0 is None else np.asarray(T_0, dtype=np.float64),
        vertices=vertices * k,
        faces=faces,
    )


def _read_stl(data: bytes, p: Path) -> tuple[FloatArray, IntArray]:
    # A binary STL may also begin with "solid", so its length decides: 80-byte header, count, 50 bytes a triangle.
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * n:
            return _read_binary_stl(data, n, p)
    if not data.lstrip().startswith(b"solid"):
        raise InvalidInput(
            f"{p}: neither a binary STL (length does not match the count) nor an ASCII STL", field="path"
        )
    return _read_ascii_stl(data, p)


def _read_binary_stl(data: bytes, n: int, p: Path) -> tuple[FloatArray, IntArray]:
    if n == 0:
        raise InvalidInput(f"{p}: binary STL without triangles", field="path")
    rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    tri = np.frombuffer(data, dtype=rec, count=n, offset=84)["v"].astype(np.float64)
    if not np.all(np.isfinite(tri)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(tri), axis=(1, 2)))[0])
        raise InvalidInput(f"{p}: triangle {bad} has a NaN or infinite coordinate", field="path", triangle=bad)
    return _merge(tri)


def _read_ascii_stl(data: bytes, p: Path) -> tuple[FloatArray, IntArray]:
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise InvalidInput(f"{p}: ASCII STL with non-ASCII bytes", field="path") from exc
    tris: list[list[float]] = []
    current: list[float] = []
    in_loop = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        words = raw.split()
        if not words:
            continue
        key = words[0]

        def bad(msg: str, lineno: int = lineno) -> InvalidInput:
            return InvalidInput(f"{p}, line {lineno}: {msg}", field="path", line=lineno)

        if key == "vertex":
            if not in_loop:
                raise bad("vertex outside 'outer loop'")
            if len(words) != 4:
                raise bad(f"expected 'vertex x y z', got {raw.strip()!r}")
            try:
                xyz = [float(w) for w in words[1:]]
            except ValueError as exc:
                raise bad(f"bad number in {raw.strip()!r}") from exc
            if not all(np.isfinite(xyz)):
                raise bad("NaN or infinite coordinate")
            current.extend(xyz)
        elif key == "outer":
            in_loop, current = True, []
        elif key == "endloop":
            if len(current) != 9:
                raise bad(f"facet with {len(current) // 3} vertices, expected 3")
            tris.append(current)
            in_loop = False
        elif key in ("solid", "facet", "endfacet", "endsolid"):
            continue
        else:
            raise bad(f"unexpected keyword {key!r}")
    if in_loop:
        raise InvalidInput(f"{p}: file ends inside a facet", field="path")
    if not tris:
        raise InvalidInput(f"{p}: ASCII STL without facets", field="path")
    return _merge(np.array(tris).reshape(-1, 3, 3))


def _merge(tri: FloatArray) -> tuple[FloatArray, IntArray]:
    vertices, inverse = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    return vertices, inverse.reshape(-1, 3).astype(np.int64)


def _read_obj(data: bytes, p: Path) -> tuple[FloatArray, IntArray]:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInput(f"{p}: OBJ file is not UTF-8 text", field="path") from exc
    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        words = raw.split("#", 1)[0].split()
        if not words:
            continue

        def bad(msg: str, lineno: int = lineno) -> InvalidInput:
            return InvalidInput(f"{p}, line {lineno}: {msg}", field="path", line=lineno)

        if words[0] == "v":
            if len(words) not in (4, 5):
                raise bad(f"expected 'v x y z [w]', got {raw.strip()!r}")
            try:
                x, y, z = (float(w) for w in words[1:4])
            except ValueError as exc:
                raise bad(f"bad number in {raw.strip()!r}") from exc
            if not all(np.isfinite((x, y, z))):
                raise bad("NaN or infinite coordinate")
            verts.append((x, y, z))
        elif words[0] == "f":
            if len(words) < 4:
                raise bad(f"a face needs at least 3 vertices, got {len(words) - 1}")
            idx: list[int] = []
            for w in words[1:]:
                head = w.split("/", 1)[0]  # 'v', 'v/vt', 'v//vn', 'v/vt/vn'
                try:
                    i = int(head)
                except ValueError as exc:
                    raise bad(f"bad vertex index {w!r}") from exc
                # OBJ indices start at 1; negative ones count back from the last vertex read so far.
                j = i - 1 if i > 0 else len(verts) + i
                if i == 0 or not 0 <= j < len(verts):
                    raise bad(f"vertex index {i} out of range (1..{len(verts)} defined so far)")
                idx.append(j)
            faces.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))  # fan triangulation
        # Other statements (vt, vn, g, o, s, usemtl, mtllib, l, ...) carry nothing the collision test needs.
    if not faces:
        raise InvalidInput(f"{p}: OBJ file without faces", field="path")
    return np.array(verts, dtype=np.float64), np.array(faces, dtype=np.int64)


# --------------------------------------------------------------------------- scene


_FIELDS: dict[str, set[str]] = {
    "box": {"type", "name", "T_0", "position", "euler_zyx", "size"},
    "sphere": {"type", "name", "centre", "radius"},
    "cylinder": {"type", "name", "T_0", "position", "euler_zyx", "radius", "height"},
    "cone": {"type", "name", "T_0", "position", "euler_zyx", "radius", "height"},
    "mesh": {"type", "name", "T_0", "position", "euler_zyx", "path", "scale"},
}


@dataclass(frozen=True, eq=False)
class Scene:
    """The fixed objects of a cell, each with a unique name."""

    objects: tuple[SceneObject, ...]

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for i, obj in enumerate(self.objects):
            if not isinstance(obj, (Box, Sphere, Cylinder, Cone, Mesh)):
                raise InvalidInput(f"objects[{i}] is not a scene object", field=f"objects[{i}]")
            if obj.name in seen:
                raise InvalidInput(f"objects[{i}].name {obj.name!r} is used twice", field=f"objects[{i}].name")
            seen.add(obj.name)

    @staticmethod
    def from_config(items: Sequence[Mapping[str, Any]], *, base_dir: str | Path | None = None) -> Scene:
        """Build a scene from configuration entries, e.g. ``{"type": "sphere", "name": "s", "centre": [...],
        "radius": 0.05}``.

        Poses are ``T_0`` (4x4 nested lists) or ``position`` (3,) m with optional ``euler_zyx`` (3,) rad
        (``Rz(a) Ry(b) Rx(c)``). Mesh ``path`` is relative to ``base_dir``. Raises :class:`ConfigError`
        naming the field, e.g. ``objects[2].radius must be positive``.
        """
        if isinstance(items, (str, bytes)) or not isinstance(items, Sequence):
            raise ConfigError("objects must be a list of objects", field="objects")
        objs: list[SceneObject] = []
        for i, item in enumerate(items):
            where = f"objects[{i}]"
            if not isinstance(item, Mapping):
                raise ConfigError(f"{where} must be a table of fields", field=where)
            try:
                objs.append(_object_from_config(item, where, base_dir))
            except ConfigError:
                raise
            except InvalidInput as exc:
                field = f"{where}.{exc.field}" if exc.field else where
                msg = exc.message if exc.message.startswith(str(exc.field)) else f"{exc.field}: {exc.message}"
                raise ConfigError(f"{where}.{msg}", field=field, **exc.details) from exc
        try:
            return Scene(tuple(objs))
        except InvalidInput as exc:
            raise ConfigError(exc.message, field=exc.field) from exc


def _object_from_config(item: Mapping[str, Any], where: str, base_dir: str | Path | None) -> SceneObject:
    kind = item.get("type")
    if kind not in _FIELDS:
        raise ConfigError(f"{where}.type must be one of {sorted(_FIELDS)}, got {kind!r}", field=f"{where}.type")
    unknown = sorted(set(item) - _FIELDS[kind])
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]} is not a field of a {kind}", field=f"{where}.{unknown[0]}")
    for key in (
        {"name"}
        | ({"size"} if kind == "box" else set())
        | ({"centre", "radius"} if kind == "sphere" else set())
        | ({"radius", "height"} if kind in ("cylinder", "cone") else set())
        | ({"path"} if kind == "mesh" else set())
    ):
        if key not in item:
            raise ConfigError(f"{where}.{key} is missing", field=f"{where}.{key}")
    name = item["name"]
    if kind == "sphere":
        return Sphere(name, item["centre"], item["radius"])
    T_0 = _config_pose(item, where)
    if kind == "box":
        return Box(name, T_0, item["size"])
    if kind == "cylinder":
        return Cylinder(name, T_0, item["radius"], item["height"])
    if kind == "cone":
        return Cone(name, T_0, item["radius"], item["height"])
    path = Path(item["path"])
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    return load_mesh(path, name=name, T_0=T_0, scale=item.get("scale", 1.0))


def _config_pose(item: Mapping[str, Any], where: str) -> FloatArray:
    if "T_0" in item:
        if "position" in item or "euler_zyx" in item:
            raise ConfigError(f"{where}.T_0 excludes position and euler_zyx", field=f"{where}.T_0")
        return _pose(item["T_0"], "T_0")
    p = as_points(item.get("position", [0.0, 0.0, 0.0]), "position")
    if p.shape != (3,):
        raise InvalidInput(f"Expected position with shape (3,), got {p.shape}", field="position")
    e = as_points(item.get("euler_zyx", [0.0, 0.0, 0.0]), "euler_zyx")
    if e.shape != (3,):
        raise InvalidInput(f"Expected euler_zyx with shape (3,), got {e.shape}", field="euler_zyx")
    return transform_from(matrix_from_euler_zyx(e[0], e[1], e[2]), p)


__all__ = [
    "Box",
    "Cone",
    "Cylinder",
    "Mesh",
    "Scene",
    "SceneObject",
    "Sphere",
    "bounding_obb",
    "load_mesh",
    "overlaps_obbs",
]
