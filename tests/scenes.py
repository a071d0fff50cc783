"""Edge-sensitive scenes for the image tests: box-like targets whose edges cross the beam's
cut cone, so that the force depends on where the edges are placed (each scene's
sensitivity to a 0.01 px dilation of the silhouette is measured by the tests, not assumed).

The truth is independent of the image pipeline: exact method 3 on the mesh's own central
projection (the shapely union of its projected faces), the conical beam's identity
(physics notes §4).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

from ibs_force.estimator.method3 import force_exact
from ibs_force.render.images import Lighting, expose_layers, target_layers
from ibs_force.render.sensor import Sensor
from ibs_force.render.targets import Target, combine, mesh_silhouette_f, study_target
from ibs_force.study import Pose, get_case, validation_camera

#: the camera of the image tests: the study's validation camera, 1024 px
CAM = validation_camera(1024)


@dataclass
class Scene:
    name: str
    target: Target
    pose: Pose
    lighting: Lighting = Lighting()
    face_levels: np.ndarray | None = None

    def truth(self, th) -> np.ndarray:
        return force_exact(th, mesh_silhouette_f(th, self.target, self.pose))


def _box(extents, centre=(0.0, 0.0, 0.0), name="box") -> Target:
    b = trimesh.creation.box(extents)
    return Target(name, b.vertices + np.asarray(centre, float), np.asarray(b.faces), convex=True)


def _frame(outer: float, inner: float, depth: float) -> Target:
    """A square frame: a plate of side ``outer`` with a square hole of side ``inner``."""
    w = (outer - inner) / 2
    o = (outer + inner) / 4
    bars = [
        _box((outer, w, depth), (0, o, 0)),
        _box((outer, w, depth), (0, -o, 0)),
        _box((w, inner, depth), (o, 0, 0)),
        _box((w, inner, depth), (-o, 0, 0)),
    ]
    return combine(*bars, name="frame")


def scenes() -> list[Scene]:
    """The edge-sensitive scenes. The cut circle has a radius of 0.75-0.86 m at 6-7 m."""
    bus = combine(
        _box((1.0, 1.0, 1.2), name="bus"), _box((2.6, 0.5, 0.03), (1.5, 0.0, 0.0), name="panel"), name="bus_panel"
    )
    two = combine(
        _box((0.6, 0.9, 0.4), (-0.55, 0.1, 0.0)), _box((0.5, 0.4, 0.3), (0.5, -0.35, 0.2)), name="two_fragments"
    )
    # sunlit box, turned so that three faces of different brightness meet the silhouette
    tone = _box((0.8, 0.6, 0.7), name="box")
    levels = np.repeat([0.35, 1.0, 0.6, 0.9, 0.5, 0.8], 2)  # per face pair: albedo
    return [
        Scene("bus_panel", bus, Pose((0.75, 0.45, 6.5), (20.0, 15.0, 10.0))),
        Scene("frame_hole", _frame(1.4, 0.9, 0.1), Pose((0.1, -0.05, 6.0), (8.0, -6.0, 12.0))),
        Scene("two_fragments", two, Pose((0.05, 0.0, 6.5), (10.0, 5.0, 25.0))),
        Scene(
            "backlit_face",
            _box((1.2, 0.9, 0.6)),
            Pose((0.45, -0.3, 6.5), (12.0, -8.0, 30.0)),
            Lighting(mode="sun", sun_dir_T=(0.2, 0.1, -1.0), ambient=0.2),
        ),
        Scene(
            "two_tone_faces",
            tone,
            Pose((-0.6, 0.45, 6.5), (25.0, 30.0, 15.0)),
            Lighting(mode="sun", sun_dir_T=(-0.5, 0.3, 1.0), ambient=0.2),
            levels,
        ),
    ]


# --- one render per scene and worker, exposed through each test's sensor -----------------
# A render is deterministic and the sensor acts on its layers alone (``render_exposures``
# against ``render_target``: test_real_camera), so the tests that see one scene through
# several sensors or lightings share its layers. Each 1024 px render costs about 0.5 s.


@lru_cache(maxsize=32)
def _study_layers(target: str, case: int, lighting: Lighting) -> np.ndarray:
    return target_layers(study_target(target), get_case(target, case).pose, CAM, lighting=lighting)


def study_image(key: tuple, sensor: Sensor = Sensor(), lighting: Lighting = Lighting()) -> np.ndarray:
    """The study's case key = (target, case) through CAM, as ``render_target`` renders it."""
    layers = _study_layers(key[0], key[1], lighting)
    return expose_layers(layers, sensor)


@lru_cache(maxsize=8)
def _scene_layers(name: str) -> np.ndarray:
    sc = next(s for s in scenes() if s.name == name)
    return target_layers(sc.target, sc.pose, CAM, lighting=sc.lighting, face_levels=sc.face_levels)


def scene_image(scene: Scene, sensor: Sensor) -> np.ndarray:
    """An edge-sensitive scene through CAM and ``sensor``, as ``render_target`` renders it."""
    layers = _scene_layers(scene.name)
    return expose_layers(layers, sensor)
