"""The rig drawn in a viser scene: every geom of its MJCF model on nested body frames that turn
with the measured joint angles, the target as a translucent ghost payload, and the boresight of
each as a ray.

    drawing = RigDrawing(server.scene, RigModel.from_config(cfg), boresight=cfg.boresight)
    drawing.show(theta, target_q)       # measured joints (3,) rad; target attitude (4,) or None
"""
from __future__ import annotations

import numpy as np

from controller.rotation import quat_apply
from controller.web.scene import PAYLOAD_BODY, RigModel, box_mesh, cylinder_mesh

__all__ = ["RigDrawing", "GHOST_RGB", "MEASURED_RAY_RGB", "TARGET_RAY_RGB", "RAY_LENGTH_M"]

GHOST_RGB = (80, 220, 120)
GHOST_OPACITY = 0.35
MEASURED_RAY_RGB = (230, 60, 50)
TARGET_RAY_RGB = (60, 200, 90)
RAY_LENGTH_M = 0.6


def _rgb(rgba) -> tuple[int, int, int]:
    return tuple(int(round(255 * max(0.0, min(1.0, c)))) for c in rgba[:3])


def _add_geom(scene, name: str, geom, color=None, opacity=None) -> None:
    """One geom at `name` (a scene path under its body's frame), in its own colour unless given."""
    color = _rgb(geom.rgba) if color is None else color
    opacity = opacity if opacity is not None else (None if geom.rgba[3] >= 0.999 else float(geom.rgba[3]))
    pose = {"position": tuple(geom.pos), "wxyz": tuple(geom.quat)}
    if geom.kind == "box":
        v, f = box_mesh(geom.size[:3])
        scene.add_mesh_simple(name, v, f, color=color, opacity=opacity, flat_shading=True, **pose)
    elif geom.kind == "cylinder":
        v, f = cylinder_mesh(geom.size[0], geom.size[1])
        scene.add_mesh_simple(name, v, f, color=color, opacity=opacity, **pose)
    elif geom.kind == "capsule":
        v, f = cylinder_mesh(geom.size[0], geom.size[1])
        scene.add_mesh_simple(name, v, f, color=color, opacity=opacity, **pose)
        for k, z in enumerate((-geom.size[1], geom.size[1])):
            end = np.array(geom.pos) + quat_apply(geom.quat, np.array([0.0, 0.0, z]))
            scene.add_icosphere(f"{name}_end{k}", radius=geom.size[0], color=color, opacity=opacity,
                                position=tuple(end))
    elif geom.kind == "sphere":
        scene.add_icosphere(name, radius=geom.size[0], color=color, opacity=opacity, **pose)
    elif geom.kind == "ellipsoid":
        scene.add_icosphere(name, radius=1.0, scale=tuple(geom.size[:3]), color=color, opacity=opacity, **pose)
    elif geom.kind == "mesh" and geom.mesh is not None:
        v, f = geom.mesh
        scene.add_mesh_simple(name, v.astype(np.float32), f.astype(np.uint32), color=color, opacity=opacity, **pose)


class RigDrawing:
    """The rig of `model` (a RigModel) in the viser scene `scene` under `prefix`. `boresight`
    (3,) in the payload frame, or None (no rays)."""

    def __init__(self, scene, model: RigModel, boresight=None, prefix: str = "/rig"):
        self.scene = scene
        self.model = model
        self.boresight = None if boresight is None else np.asarray(boresight, dtype=float)
        self.prefix = prefix
        self._paths: dict[str, str] = {"": prefix}
        self._frames = {}
        scene.add_frame(prefix, show_axes=False)
        for body in model.bodies:
            path = f"{self._paths[body.parent]}/{body.name}"
            self._paths[body.name] = path
            self._frames[body.name] = scene.add_frame(path, show_axes=False, position=tuple(body.pos),
                                                      wxyz=tuple(body.quat))
        for geom in model.geoms:
            if geom.kind == "plane":
                half = geom.size[:2] if geom.size[0] > 0 else (1.0, 1.0)
                scene.add_grid(f"{prefix}/{geom.name}", width=2 * half[0], height=2 * half[1], cell_size=0.1,
                               section_size=0.5, position=tuple(geom.pos))
                continue
            _add_geom(scene, f"{self._paths[geom.body]}/{geom.name}", geom)
        # the ghost: the payload's own geoms (and any body it carries), translucent, posed as the target
        self.ghost = scene.add_frame("/target", show_axes=False, visible=False)
        ghost_bodies = model.subtree(PAYLOAD_BODY)
        self._ghost_frames = {}
        for name in ghost_bodies[1:]:
            body = model.body(name)
            parent = "/target" if body.parent == PAYLOAD_BODY else self._ghost_frames[body.parent].name
            self._ghost_frames[name] = scene.add_frame(f"{parent}/{name}", show_axes=False, position=tuple(body.pos),
                                                       wxyz=tuple(body.quat))
        for geom in model.geoms:
            if geom.body in ghost_bodies:
                parent = "/target" if geom.body == PAYLOAD_BODY else self._ghost_frames[geom.body].name
                _add_geom(scene, f"{parent}/{geom.name}", geom, color=GHOST_RGB, opacity=GHOST_OPACITY)
        self._rays = None
        if self.boresight is not None:
            self._rays = scene.add_line_segments("/boresight", points=np.zeros((2, 2, 3), np.float32),
                                                 colors=np.array([[MEASURED_RAY_RGB] * 2, [TARGET_RAY_RGB] * 2],
                                                                 np.uint8), thickness=3.0, thickness_units="screen")

    def payload_position(self, theta) -> np.ndarray:
        return self.model.payload_pose(theta)[0]

    def show(self, theta, target_q=None) -> None:
        """Pose the rig at measured joints theta (3,) rad; the ghost at the payload's place with
        the target attitude (4,) (hidden when None); the rays along both boresights."""
        theta = np.asarray(theta, dtype=float)
        for body in self.model.bodies:
            if body.joint is not None:
                pos, quat = self.model.local_pose(body, theta)
                frame = self._frames[body.name]
                frame.position = tuple(pos)
                frame.wxyz = tuple(quat)
        pos, q = self.model.payload_pose(theta)
        has_target = target_q is not None and np.all(np.isfinite(target_q))
        if has_target:
            self.ghost.position = tuple(pos)
            self.ghost.wxyz = tuple(np.asarray(target_q, dtype=float))
        self.ghost.visible = bool(has_target)
        if self._rays is not None:
            a = quat_apply(q, self.boresight) * RAY_LENGTH_M
            b = quat_apply(target_q, self.boresight) * RAY_LENGTH_M if has_target else np.zeros(3)
            self._rays.points = np.array([[pos, pos + a], [pos, pos + b]], dtype=np.float32)
