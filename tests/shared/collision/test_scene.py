"""Scene objects: narrow phase against python-fcl, mesh loaders, configuration errors."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from shared.collision.fcl_backend import fcl_object, fcl_overlaps
from shared.collision.obb import OBBs
from shared.collision.scene import (
    Box,
    Cone,
    Cylinder,
    Mesh,
    Scene,
    Sphere,
    bounding_obb,
    load_mesh,
    overlaps_obbs,
)
from shared.errors import ConfigError, InvalidInput, InvalidPose
from shared.kinematics.transforms import matrix_from_quaternion, transform_from

CUBE_V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
# the 12 triangles of the cube's 6 faces, indices into CUBE_V (bit 2: x, bit 1: y, bit 0: z)
CUBE_QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
CUBE_F = np.array([t for q in CUBE_QUADS for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return matrix_from_quaternion(q / np.linalg.norm(q, axis=1, keepdims=True))


def random_boxes(rng: np.random.Generator, n: int, spread: float) -> OBBs:
    return OBBs(rng.uniform(-spread, spread, (n, 3)), random_rotations(rng, n), rng.uniform(0.01, 0.15, (n, 3)))


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return transform_from(random_rotations(rng, 1)[0], rng.uniform(-0.05, 0.05, 3))


def test_sphere_is_exact() -> None:
    rng = np.random.default_rng(10)
    boxes = random_boxes(rng, 6000, spread=0.2)
    sphere = Sphere("s", rng.uniform(-0.05, 0.05, 3), 0.12)
    ours = overlaps_obbs(sphere, boxes)
    ref = fcl_overlaps(sphere, boxes)
    # distance from the centre to each box, by projecting onto the box and clamping
    local = np.einsum("nji,nj->ni", boxes.R, sphere.centre - boxes.centre)
    dist = np.linalg.norm(local - np.clip(local, -boxes.half, boxes.half), axis=1)
    near = np.abs(dist - sphere.radius) < 1e-7
    assert not np.any((ours != ref) & ~near)
    assert 0.2 < ours.mean() < 0.8


def test_sphere_grazing_a_box() -> None:
    box = OBBs(np.zeros(3), np.eye(3), np.array([0.1, 0.2, 0.3]))
    corner = np.array([0.1, 0.2, 0.3])
    out = corner / np.linalg.norm(corner)
    for eps, expected in ((-1e-6, True), (1e-6, False)):
        s = Sphere("s", corner + (0.05 + eps) * out, 0.05)
        assert bool(overlaps_obbs(s, box)) is expected
        assert bool(fcl_overlaps(s, box)) is expected


def test_box_object_is_exact() -> None:
    rng = np.random.default_rng(11)
    boxes = random_boxes(rng, 6000, spread=0.2)
    obj = Box("b", random_pose(rng), np.array([0.2, 0.1, 0.3]))
    ours = overlaps_obbs(obj, boxes)
    assert np.array_equal(ours, fcl_overlaps(obj, boxes))
    assert 0.2 < ours.mean() < 0.8


@pytest.mark.parametrize(
    "make",
    [
        lambda T: Cylinder("c", T, 0.08, 0.3),
        lambda T: Cone("k", T, 0.1, 0.25),
        lambda T: Mesh("m", T, CUBE_V * np.array([0.05, 0.1, 0.07]), CUBE_F),
        lambda T: Mesh("t", T, np.array([[0, 0, 0], [0.2, 0, 0], [0, 0.15, 0.05]]), np.array([[0, 1, 2]])),
    ],
)
def test_cylinder_cone_mesh_are_conservative(make: object) -> None:
    rng = np.random.default_rng(12)
    obj = make(random_pose(rng))  # type: ignore[operator]
    boxes = random_boxes(rng, 5000, spread=0.4)
    ours = overlaps_obbs(obj, boxes)
    ref = fcl_overlaps(obj, boxes)
    assert ref.sum() > 100
    assert not np.any(ref & ~ours), "a collision reported by fcl is missed"
    assert ours.mean() < 0.9  # and the test is not trivially true


def test_fcl_cone_has_its_base_at_minus_half_height() -> None:
    cone = Cone("k", np.eye(4), 0.1, 0.2)
    probe = OBBs(np.array([0.0, 0.0, 0.0]), np.eye(3), np.full(3, 1e-4))
    near_base = OBBs(np.array([0.09, 0.0, -0.099]), np.eye(3), np.full(3, 1e-4))
    near_apex = OBBs(np.array([0.09, 0.0, 0.099]), np.eye(3), np.full(3, 1e-4))
    assert fcl_overlaps(cone, probe) and fcl_overlaps(cone, near_base) and not fcl_overlaps(cone, near_apex)
    assert overlaps_obbs(cone, near_base)


def test_bounding_obb_contains_the_object() -> None:
    rng = np.random.default_rng(13)
    T = random_pose(rng)
    mesh = Mesh("m", T, rng.normal(size=(50, 3)) * 0.1, np.array([[0, 1, 2], [3, 4, 5]]))
    box = bounding_obb(mesh)
    local = np.einsum("ji,nj->ni", box.R, (mesh.vertices @ T[:3, :3].T + T[:3, 3]) - box.centre)
    assert np.all(np.abs(local) <= box.half + 1e-12)
    assert np.any(np.isclose(np.abs(local), box.half, atol=1e-12))  # tight
    b = Box("b", T, np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(bounding_obb(b).half, [0.05, 0.1, 0.15])


# --------------------------------------------------------------------------- mesh loaders


def triangles(mesh: Mesh) -> set[tuple[tuple[float, ...], ...]]:
    return {tuple(sorted(tuple(np.round(v, 9)) for v in mesh.vertices[f])) for f in mesh.faces}


def expected_cube_triangles(scale: float) -> set[tuple[tuple[float, ...], ...]]:
    return {tuple(sorted(tuple(np.round(v, 9)) for v in CUBE_V[f] * scale)) for f in CUBE_F}


def write_ascii_stl(path: Path) -> None:
    lines = ["solid cube"]
    for f in CUBE_F:
        lines += ["  facet normal 0 0 0", "    outer loop"]
        lines += [f"      vertex {x:.1f} {y:.1f} {z:.1f}" for x, y, z in CUBE_V[f]]
        lines += ["    endloop", "  endfacet"]
    lines.append("endsolid cube")
    path.write_text("\n".join(lines) + "\n")


def test_ascii_stl(tmp_path: Path) -> None:
    p = tmp_path / "cube.stl"
    write_ascii_stl(p)
    mesh = load_mesh(p, scale=1e-3)
    assert mesh.name == "cube"
    assert mesh.vertices.shape == (8, 3) and mesh.faces.shape == (12, 3)
    assert triangles(mesh) == expected_cube_triangles(1e-3)


def test_binary_stl_even_with_a_solid_header(tmp_path: Path) -> None:
    p = tmp_path / "cube.stl"
    body = b"".join(struct.pack("<12fH", 0, 0, 0, *CUBE_V[f].ravel(), 0) for f in CUBE_F)
    p.write_bytes(b"solid looks like ascii".ljust(80, b" ") + struct.pack("<I", len(CUBE_F)) + body)
    mesh = load_mesh(p, name="part", scale=2.0)
    assert mesh.name == "part"
    assert triangles(mesh) == expected_cube_triangles(2.0)


def test_obj_with_quads_slashes_comments_and_negative_indices(tmp_path: Path) -> None:
    p = tmp_path / "cube.obj"
    lines = ["# a cube", "o cube", "mtllib none.mtl"]
    lines += [f"v {x} {y} {z}" for x, y, z in CUBE_V]
    lines += ["vt 0 0", "vn 0 0 1", "s off"]
    forms = ["{}", "{}/1", "{}//1", "{}/1/1"]
    for k, q in enumerate(CUBE_QUADS):
        if k == 5:  # relative indices: -8 is the first vertex
            lines.append("f " + " ".join(str(i - 8) for i in q) + "  # last face")
        else:
            lines.append("f " + " ".join(forms[(k + j) % 4].format(i + 1) for j, i in enumerate(q)))
    p.write_text("\n".join(lines) + "\n")
    mesh = load_mesh(p, T_0=transform_from(np.eye(3), [1.0, 0.0, 0.0]))
    assert mesh.faces.shape == (12, 3)
    assert triangles(mesh) == expected_cube_triangles(1.0)
    np.testing.assert_allclose(bounding_obb(mesh).centre, [1.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("name", "text", "line"),
    [
        ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1\nf 1 2 3\n", 3),
        ("b.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", 4),
        ("c.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2\n", 5),
        ("d.obj", "v 0 0 0\nv 1 x 0\n", 2),
        ("e.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/a 0\n", 4),
        ("f.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 zero\n", 5),
        ("g.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\n", 6),
        ("h.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertx 1 0 0\n", 5),
    ],
)
def test_malformed_text_files_name_the_file_and_line(tmp_path: Path, name: str, text: str, line: int) -> None:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InvalidInput) as info:
        load_mesh(p)
    assert str(p) in str(info.value)
    assert f"line {line}:" in str(info.value)
    assert info.value.details["line"] == line


def test_malformed_files_without_lines(tmp_path: Path) -> None:
    cases = {
        "short.stl": b"\x00" * 90,  # binary, but the length does not match the count
        "empty.obj": b"v 0 0 0\n",
        "open.stl": b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n",
        "part.ply": b"ply\n",
    }
    for name, data in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(InvalidInput, match=name):
            load_mesh(p)
    with pytest.raises(InvalidInput, match="no such"):
        load_mesh(tmp_path / "missing.stl")
    with pytest.raises(InvalidInput, match="scale"):
        load_mesh(tmp_path / "empty.obj", scale=-1.0)


def test_fcl_mesh_agrees_on_a_cube(tmp_path: Path) -> None:
    cube = Mesh("m", np.eye(4), CUBE_V * 0.1, CUBE_F)
    assert fcl_object(cube) is not None
    inside = OBBs(np.zeros(3), np.eye(3), np.full(3, 0.01))
    # fcl treats the mesh as a surface; ours as a solid (documented)
    assert not fcl_overlaps(cube, inside) and overlaps_obbs(cube, inside)
    crossing = OBBs(np.array([0.1, 0.0, 0.0]), np.eye(3), np.full(3, 0.01))
    assert fcl_overlaps(cube, crossing) and overlaps_obbs(cube, crossing)


# --------------------------------------------------------------------------- scene and validation


def test_scene_from_config(tmp_path: Path) -> None:
    write_ascii_stl(tmp_path / "cube.stl")
    scene = Scene.from_config(
        [
            {"type": "box", "name": "table", "position": [0, 0, -0.1], "size": [1.0, 0.8, 0.02]},
            {"type": "sphere", "name": "organ", "centre": [0.1, 0.0, 0.05], "radius": 0.04},
            {"type": "cylinder", "name": "port", "T_0": np.eye(4).tolist(), "radius": 0.005, "height": 0.1},
            {
                "type": "cone",
                "name": "tip",
                "position": [0, 0, 0.2],
                "euler_zyx": [0.1, 0.2, 0.3],
                "radius": 0.01,
                "height": 0.02,
            },
            {"type": "mesh", "name": "phantom", "path": "cube.stl", "scale": 1e-3},
        ],
        base_dir=tmp_path,
    )
    assert [o.name for o in scene.objects] == ["table", "organ", "port", "tip", "phantom"]
    assert isinstance(scene.objects[4], Mesh) and np.max(scene.objects[4].vertices) == pytest.approx(1e-3)


GOOD = [
    {"type": "box", "name": "a", "size": [1, 1, 1]},
    {"type": "sphere", "name": "b", "centre": [0, 0, 0], "radius": 1.0},
]


@pytest.mark.parametrize(
    ("entry", "field", "message"),
    [
        (
            {"type": "sphere", "name": "s", "centre": [0, 0, 0], "radius": -1.0},
            "objects[2].radius",
            "objects[2].radius must be positive",
        ),
        ({"type": "sphere", "name": "s", "centre": [0, 0], "radius": 1.0}, "objects[2].centre", "shape"),
        ({"type": "box", "name": "s", "size": [1, -1, 1]}, "objects[2].size", "positive"),
        (
            {"type": "box", "name": "s", "size": [1, 1, 1], "T_0": np.full((4, 4), np.nan).tolist()},
            "objects[2].T_0",
            "NaN",
        ),
        ({"type": "cylinder", "name": "s", "radius": 1.0}, "objects[2].height", "missing"),
        (
            {"type": "cone", "name": "s", "radius": 1.0, "height": 1.0, "colour": "red"},
            "objects[2].colour",
            "not a field",
        ),
        ({"type": "torus", "name": "s"}, "objects[2].type", "one of"),
        ({"type": "box", "name": "a", "size": [1, 1, 1]}, "objects[2].name", "twice"),
        ({"type": "mesh", "name": "m", "path": "nope.stl"}, "objects[2].path", "no such"),
    ],
)
def test_config_errors_name_the_field(entry: dict[str, object], field: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        Scene.from_config([*GOOD, entry])
    assert info.value.field == field
    assert message in str(info.value)
    assert str(info.value).startswith(field) or field in str(info.value)


def test_objects_reject_bad_input_naming_the_argument() -> None:
    with pytest.raises(InvalidPose, match="T_0"):
        Box("b", np.full((4, 4), np.nan), np.ones(3))
    with pytest.raises(InvalidInput, match="T_0"):
        Cylinder("c", np.eye(4)[None], 1.0, 1.0)
    with pytest.raises(InvalidInput, match="size"):
        Box("b", np.eye(4), np.array([1.0, 0.0, 1.0]))
    with pytest.raises(InvalidInput, match="radius"):
        Sphere("s", np.zeros(3), float("nan"))
    with pytest.raises(InvalidInput, match="faces"):
        Mesh("m", np.eye(4), CUBE_V, np.array([[0, 1, 8]]))
    with pytest.raises(InvalidInput, match="faces"):
        Mesh("m", np.eye(4), CUBE_V, np.array([[0.0, 1.0, 2.0]]))
    with pytest.raises(InvalidInput, match="boxes"):
        overlaps_obbs(Sphere("s", np.zeros(3), 1.0), np.zeros((3, 3)))  # type: ignore[arg-type]
