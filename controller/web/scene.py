"""The rig as the browser draws it, read from its MJCF model: bodies, joints and geoms (shapes,
sizes, colours and poses straight from the model file, one source of truth with the simulator),
and the forward kinematics that poses every body from the three joint angles.

    model = RigModel.from_config(cfg)              # compiles cfg.model_path with MuJoCo
    poses = model.body_poses(theta)                # {body: (position (3,) m, quat (4,))} in the base frame
    for geom in model.geoms: ...                   # Geom(name, body, kind, size, rgba, pos, quat)

MuJoCo is imported here, lazily (only when a model is read), so `import controller` stays light;
the simulator's own code (sim/) is never imported. Quaternions are w-first, active, parent <- child.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.rotation import quat_apply, quat_from_axis_angle, quat_multiply

__all__ = ["RigModel", "Body", "Geom", "SceneError", "PAYLOAD_BODY", "box_mesh", "cylinder_mesh"]

PAYLOAD_BODY = "payload"


class SceneError(ValueError):
    """A model file the browser view cannot draw (missing, does not compile, no payload body, a
    config joint it lacks): the message names the file."""


@dataclass(frozen=True)
class Geom:
    """One shape of the model. kind: "box" (size = half extents (3,) m), "cylinder" (radius,
    half height; axis z), "sphere" (radius), "capsule" (radius, half height of the straight part;
    axis z), "ellipsoid" (semi-axes (3,)), "plane" (half extents x, y), "mesh" (vertices (V, 3),
    faces (F, 3) in `mesh`); rgba in 0..1; pos (3,) m and quat (4,) in its body's frame."""

    name: str
    body: str
    kind: str
    size: tuple
    rgba: tuple
    pos: np.ndarray
    quat: np.ndarray
    mesh: tuple | None = None


@dataclass(frozen=True)
class Body:
    """One body: its parent's name ("" for the world), its pose in the parent at the zero pose,
    and the config joint (index, axis (3,) and anchor (3,) in this body's frame) that turns it,
    or joint None for a body fixed to its parent."""

    name: str
    parent: str
    pos: np.ndarray
    quat: np.ndarray
    joint: int | None = None
    axis: np.ndarray | None = None
    anchor: np.ndarray | None = None


_KINDS = {0: "plane", 2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box", 7: "mesh"}


class RigModel:
    """The bodies (parents first) and geoms of a rig's MJCF model, with ``joint_names`` (the
    config's, outer first) bound to the model's hinges by name."""

    def __init__(self, bodies: list[Body], geoms: list[Geom], joint_names, source: str):
        self.bodies = bodies
        self.geoms = geoms
        self.joint_names = tuple(joint_names)
        self.source = source
        self._by_name = {b.name: b for b in bodies}
        if PAYLOAD_BODY not in self._by_name:
            raise SceneError(f"{source}: no body named {PAYLOAD_BODY!r} to draw as the payload")

    @classmethod
    def from_config(cls, cfg) -> "RigModel":
        """Compile the model file the rig config names (cfg.model_path) and bind its joints."""
        return cls.from_file(cfg.model_path, cfg.joint_names)

    @classmethod
    def from_file(cls, path, joint_names) -> "RigModel":
        path = Path(path)
        if not path.is_file():
            raise SceneError(f"model file not found: {path}")
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        try:
            m = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise SceneError(f"{path}: does not compile: {first}") from None
        names = list(joint_names)
        joints = {}
        for name in names:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise SceneError(f"{path}: no joint named {name!r} (the rig config's)")
            joints[int(m.jnt_bodyid[jid])] = (names.index(name), jid)
        bodies = []
        for b in range(1, m.nbody):
            parent = int(m.body_parentid[b])
            j = joints.get(b)
            bodies.append(Body(name=m.body(b).name, parent="" if parent == 0 else m.body(parent).name,
                               pos=m.body_pos[b].copy(), quat=m.body_quat[b].copy(),
                               joint=None if j is None else j[0],
                               axis=None if j is None else m.jnt_axis[j[1]].copy(),
                               anchor=None if j is None else m.jnt_pos[j[1]].copy()))
        geoms = []
        for g in range(m.ngeom):
            kind = _KINDS.get(int(m.geom_type[g]))
            if kind is None:
                continue
            mat = int(m.geom_matid[g])
            rgba = m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g]
            body = int(m.geom_bodyid[g])
            size = tuple(float(v) for v in m.geom_size[g])
            mesh = None
            if kind == "mesh":
                mid = int(m.geom_dataid[g])
                v0, nv = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
                f0, nf = int(m.mesh_faceadr[mid]), int(m.mesh_facenum[mid])
                mesh = (m.mesh_vert[v0:v0 + nv].copy(), m.mesh_face[f0:f0 + nf].copy())
            geoms.append(Geom(name=m.geom(g).name or f"geom{g}", body="" if body == 0 else m.body(body).name,
                              kind=kind, size=size, rgba=tuple(float(c) for c in rgba),
                              pos=m.geom_pos[g].copy(), quat=m.geom_quat[g].copy(), mesh=mesh))
        return cls(bodies, geoms, names, str(path))

    def body(self, name: str) -> Body:
        return self._by_name[name]

    def local_pose(self, body: Body, theta) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), quat (4,)) of `body` in its parent's frame at joint angles theta (3,) rad."""
        if body.joint is None:
            return body.pos, body.quat
        turn = quat_from_axis_angle(body.axis, float(theta[body.joint]))
        # a hinge at `anchor` (body frame): the body turns about that point
        offset = body.anchor - quat_apply(turn, body.anchor)
        return body.pos + quat_apply(body.quat, offset), quat_multiply(body.quat, turn)

    def body_poses(self, theta) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{body: (position (3,) m, quat (4,))} in the base (world) frame at joint angles theta (3,)."""
        theta = np.asarray(theta, dtype=float)
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {"": (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))}
        for body in self.bodies:                       # MuJoCo lists parents before children
            p_pos, p_quat = out[body.parent]
            pos, quat = self.local_pose(body, theta)
            out[body.name] = (p_pos + quat_apply(p_quat, pos), quat_multiply(p_quat, quat))
        return out

    def payload_pose(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,) m, attitude quat (4,)) of the payload body at joint angles theta."""
        return self.body_poses(theta)[PAYLOAD_BODY]

    def subtree(self, root: str) -> list[str]:
        """`root` and every body below it, parents first."""
        names = [root]
        for body in self.bodies:
            if body.parent in names:
                names.append(body.name)
        return names


def box_mesh(half) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (8, 3) float32, faces (12, 3) uint32) of a box with half extents `half` (3,),
    faces wound outward."""
    hx, hy, hz = (float(v) for v in half)
    v = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)], dtype=np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return v, np.array(faces, dtype=np.uint32)


def cylinder_mesh(radius: float, half_height: float, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a closed cylinder along z, centred at the origin, faces wound outward."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack((radius * np.cos(a), radius * np.sin(a)))
    bottom = np.column_stack((ring, np.full(segments, -half_height)))
    top = np.column_stack((ring, np.full(segments, half_height)))
    v = np.vstack((bottom, top, [[0, 0, -half_height], [0, 0, half_height]])).astype(np.float32)
    cb, ct = 2 * segments, 2 * segments + 1
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [(i, j, segments + j), (i, segments + j, segments + i), (cb, j, i), (ct, segments + i, segments + j)]
    return v, np.array(faces, dtype=np.uint32)
