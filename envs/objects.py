"""Procedurally generated objects in classes, for MT3's task family (issue 14).

Each class draws per-instance dimensions from its ranges (``make_object(cls, seed)``), and
:func:`add_object` builds the instance into a ``mujoco.MjSpec`` scene from boxes and cylinders
(hollow shapes are rings of box segments, so a mug can hold a peg and a hole can take one).
Instances are identified by ``(class, seed)``: a seen/unseen split is a split of seeds.

| class | built from | varies |
|---|---|---|
| ``box`` | one box | the three half-sizes |
| ``mug`` | a ring of wall segments, a bottom, a handle | radius, height, handle size |
| ``bowl`` | a wide, low ring and a bottom | radius, height |
| ``peg`` | a square rod | width, height |
| ``hole`` | four blocks around a square opening | opening (a peg's width + clearance), block height |
| ``drawer`` | a fixed cabinet and a sliding tray with a handle (a slide joint) | width, depth, handle length |

Every geom of an object is named ``<name>/<part>``, so a segmentation mask of the object is
the set of geoms whose name starts with ``<name>/``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import mujoco
import numpy as np

__all__ = ["HANDLE_OUT", "OBJECT_CLASSES", "ObjectInstance", "add_object", "make_object", "object_geoms"]

#: class -> parameter -> (low, high) in metres (counts are ints).
OBJECT_CLASSES: dict[str, dict[str, tuple[float, float]]] = {
    "box": {"sx": (0.015, 0.03), "sy": (0.015, 0.03), "sz": (0.015, 0.035)},
    "mug": {"radius": (0.03, 0.045), "height": (0.06, 0.1), "handle": (0.02, 0.035)},
    "bowl": {"radius": (0.05, 0.08), "height": (0.025, 0.045)},
    "peg": {"width": (0.012, 0.02), "height": (0.06, 0.1)},
    "hole": {"opening": (0.016, 0.026), "height": (0.03, 0.05)},
    "drawer": {"width": (0.1, 0.16), "depth": (0.08, 0.12), "handle": (0.05, 0.08)},
}
_WALL, _SEGMENTS = 0.004, 16
HANDLE_OUT = 0.06  # the drawer's handle bar: this far in front of the tray (m)  # hollow shapes: wall half-thickness and segments per ring


@dataclass(frozen=True)
class ObjectInstance:
    """One object: its ``cls``, the ``seed`` that drew it, and its dimensions ``params``."""

    cls: str
    seed: int
    params: dict = field(default_factory=dict)


def make_object(cls: str, seed: int) -> ObjectInstance:
    """The instance ``seed`` of class ``cls`` (dimensions uniform in the class's ranges)."""
    if cls not in OBJECT_CLASSES:
        raise ValueError(f"make_object: unknown class {cls!r}; the classes are {sorted(OBJECT_CLASSES)}")
    rng = np.random.default_rng([zlib.crc32(cls.encode()), seed])  # stable across processes (str hash is not)
    return ObjectInstance(cls, seed, {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in OBJECT_CLASSES[cls].items()})


def _ring(body, name: str, radius: float, height: float, z0: float, rgba) -> None:
    """A hollow cylinder of ``_SEGMENTS`` box segments (outer radius ``radius``), from z0 to z0 + height."""
    half_len = radius * np.tan(np.pi / _SEGMENTS) + _WALL
    for k in range(_SEGMENTS):
        a = 2 * np.pi * k / _SEGMENTS
        r = radius - _WALL
        body.add_geom(name=f"{name}/wall{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[_WALL, half_len, height / 2],
                      pos=[r * np.cos(a), r * np.sin(a), z0 + height / 2], euler=[0, 0, np.degrees(a)], rgba=rgba)


def add_object(spec: mujoco.MjSpec, obj: ObjectInstance, name: str, pos=(0.0, 0.0, 0.0), yaw: float = 0.0,
               *, free: bool = True, mocap: bool = False, rgba=(0.8, 0.3, 0.2, 1.0)):
    """Build ``obj`` into ``spec``'s world as body ``name`` at ``pos`` (its base on z = pos[2]), turned by ``yaw``.

    Movable classes get a free joint (``free``); ``hole`` and the drawer's cabinet are fixed
    (``mocap=True`` makes them mocap bodies, so a scene can move them per episode), the drawer's tray slides along the cabinet's x axis (joint ``<name>/slide``). Returns the body.
    """
    p, rgba = obj.params, list(rgba)
    body = spec.worldbody.add_body(name=name, pos=list(pos), euler=[0, 0, float(np.degrees(yaw))],
                                   mocap=bool(mocap and obj.cls in ("hole", "drawer")))
    box = mujoco.mjtGeom.mjGEOM_BOX
    if free and obj.cls not in ("hole", "drawer"):
        body.add_freejoint(name=f"{name}/free")
    if obj.cls == "box":
        body.add_geom(name=f"{name}/body", type=box, size=[p["sx"], p["sy"], p["sz"]], pos=[0, 0, p["sz"]], rgba=rgba)
    elif obj.cls in ("mug", "bowl"):
        _ring(body, name, p["radius"], p["height"], _WALL * 2, rgba)
        body.add_geom(name=f"{name}/bottom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[p["radius"], _WALL, 0],
                      pos=[0, 0, _WALL], rgba=rgba)
        if obj.cls == "mug":
            h = p["handle"]
            body.add_geom(name=f"{name}/handle", type=box, size=[h / 2, _WALL, p["height"] * 0.3],
                          pos=[p["radius"] + h / 2, 0, p["height"] * 0.55], rgba=rgba)
    elif obj.cls == "peg":
        w = p["width"]
        body.add_geom(name=f"{name}/body", type=box, size=[w / 2, w / 2, p["height"] / 2], pos=[0, 0, p["height"] / 2],
                      rgba=rgba)
    elif obj.cls == "hole":
        o, h, t = p["opening"] / 2, p["height"] / 2, 0.02  # half-opening, half-height, block half-thickness
        for k, (x, y, sx, sy) in enumerate([(o + t, 0, t, o + 2 * t), (-o - t, 0, t, o + 2 * t),
                                            (0, o + t, o, t), (0, -o - t, o, t)]):
            body.add_geom(name=f"{name}/block{k}", type=box, size=[sx, sy, h], pos=[x, y, h], rgba=rgba)
    elif obj.cls == "drawer":
        w, d, hl, h = p["width"] / 2, p["depth"] / 2, p["handle"] / 2, 0.03
        for k, (x, y, sx, sy, sz, z) in enumerate([(0, w, d, _WALL, h, h), (0, -w, d, _WALL, h, h),
                                                   (-d, 0, _WALL, w, h, h), (0, 0, d, w, _WALL, 2 * h + _WALL)]):
            body.add_geom(name=f"{name}/cabinet{k}", type=box, size=[sx, sy, sz], pos=[x, y, z], rgba=rgba)
        tray = body.add_body(name=f"{name}/tray", pos=[0, 0, 0])
        tray.add_joint(name=f"{name}/slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0], range=[0, 1.6 * d],
                       damping=2.0)
        tray.add_geom(name=f"{name}/tray", type=box, size=[d - _WALL, w - 2 * _WALL, h * 0.8],
                      pos=[_WALL, 0, h * 0.8 + _WALL], rgba=rgba, mass=0.2)
        # a bar 6 cm out on two stubs at its ends, so an open gripper (8 cm) straddles it clear of the front
        tray.add_geom(name=f"{name}/handle", type=box, size=[0.006, hl, 0.006], pos=[d + HANDLE_OUT, 0, h],
                      rgba=rgba, mass=0.01)
        for k, y in enumerate((hl - 0.004, 0.004 - hl)):
            tray.add_geom(name=f"{name}/stub{k}", type=box, size=[HANDLE_OUT / 2, 0.004, 0.006],
                          pos=[d + HANDLE_OUT / 2, y, h],
                          rgba=rgba, mass=0.005)
    return body


def object_geoms(model: mujoco.MjModel, name: str) -> list[int]:
    """Ids of the geoms of object ``name`` (named ``<name>/...``): its segmentation mask's ids."""
    ids = [g for g in range(model.ngeom) if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(name + "/")]
    if not ids:
        raise ValueError(f"object_geoms: no geom of an object {name!r} in the model")
    return ids
