"""python-fcl as the reference collision backend (thesis 3.2).

An adapter: it turns :class:`~shared.collision.obb.OBBs` and the scene objects
of :mod:`~shared.collision.scene` into ``fcl.CollisionObject`` and asks FCL,
one ``fcl.collide`` call per pair. It is slow (a Python loop, about 10 us a
pair) and exists so that the NumPy tests have an independent reference.

FCL's primitives match ours: ``fcl.Box`` takes full extents, ``fcl.Cylinder``
and ``fcl.Cone`` are centred on their frame with the axis along z, the cone's
base at ``-h/2`` and apex at ``+h/2``. A mesh becomes an ``fcl.BVHModel``, which
FCL treats as a surface: a box entirely inside a closed mesh does not collide
with it here, while it does in :func:`~shared.collision.scene.overlaps_obbs`.
"""

from __future__ import annotations

import fcl
import numpy as np

from shared.collision.obb import BoolArray, OBBs
from shared.collision.scene import Box, Cone, Cylinder, Mesh, SceneObject, Sphere
from shared.errors import InvalidInput


def _transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def fcl_object(obj: SceneObject | OBBs) -> fcl.CollisionObject:
    """An FCL collision object for a scene object or a single box (an OBBs of batch shape ``()``)."""
    if isinstance(obj, OBBs):
        if obj.shape != ():
            raise InvalidInput(f"Expected a single box (batch shape ()), got {obj.shape}", field="obj")
        geom = fcl.Box(*(2.0 * obj.half))
        return fcl.CollisionObject(geom, fcl.Transform(np.array(obj.R), np.array(obj.centre)))
    if isinstance(obj, Box):
        return fcl.CollisionObject(fcl.Box(*obj.size), _transform(obj.T_0))
    if isinstance(obj, Sphere):
        return fcl.CollisionObject(fcl.Sphere(obj.radius), fcl.Transform(np.eye(3), np.array(obj.centre)))
    if isinstance(obj, Cylinder):
        return fcl.CollisionObject(fcl.Cylinder(obj.radius, obj.height), _transform(obj.T_0))
    if isinstance(obj, Cone):
        return fcl.CollisionObject(fcl.Cone(obj.radius, obj.height), _transform(obj.T_0))
    if isinstance(obj, Mesh):
        model = fcl.BVHModel()
        model.beginModel(obj.vertices.shape[0], obj.faces.shape[0])
        model.addSubModel(obj.vertices, obj.faces.astype(np.int32))
        model.endModel()
        return fcl.CollisionObject(model, _transform(obj.T_0))
    raise InvalidInput(f"Expected a scene object or OBBs, got {type(obj).__name__}", field="obj")


def _box_objects(boxes: OBBs) -> list[fcl.CollisionObject]:
    flat = boxes.reshape(-1)
    return [fcl_object(flat[i]) for i in range(flat.shape[0])]


def _collide(o1: fcl.CollisionObject, o2: fcl.CollisionObject, request: fcl.CollisionRequest) -> bool:
    return bool(fcl.collide(o1, o2, request, fcl.CollisionResult()) > 0)


def fcl_obb_overlap(a: OBBs, b: OBBs) -> BoolArray:
    """Reference for :func:`~shared.collision.obb.obb_overlap`: elementwise over the broadcast batch."""
    try:
        shape = np.broadcast_shapes(a.shape, b.shape)
    except ValueError as exc:
        raise InvalidInput(f"Batch shapes {a.shape} of a and {b.shape} of b do not broadcast", field="b") from exc
    a_ = OBBs.trusted(*(np.broadcast_to(x, (*shape, *x.shape[len(a.shape) :])) for x in (a.centre, a.R, a.half)))
    b_ = OBBs.trusted(*(np.broadcast_to(x, (*shape, *x.shape[len(b.shape) :])) for x in (b.centre, b.R, b.half)))
    request = fcl.CollisionRequest()
    objs_a, objs_b = _box_objects(a_), _box_objects(b_)
    out = np.fromiter((_collide(p, q, request) for p, q in zip(objs_a, objs_b, strict=True)), np.bool_, len(objs_a))
    return out.reshape(shape)


def fcl_overlaps(obj: SceneObject, boxes: OBBs) -> BoolArray:
    """Reference for :func:`~shared.collision.scene.overlaps_obbs`: ``obj`` against each box, ``(...)`` bool."""
    request = fcl.CollisionRequest()
    o = fcl_object(obj)
    objs = _box_objects(boxes)
    out = np.fromiter((_collide(o, q, request) for q in objs), np.bool_, len(objs))
    return out.reshape(boxes.shape)


__all__ = ["fcl_obb_overlap", "fcl_object", "fcl_overlaps"]
