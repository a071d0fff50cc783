"""Random scenes for the honesty run: composite targets nobody designed, drawn from a seed.

A scene is drawn from ``numpy.random.default_rng((seed, index))``: the pair alone gives it
back (``draw_scene``), whatever other scenes were drawn. Its target is a few fragments
(boxes, thin panels, cylinders, truss bars) at random sizes and placements, each closed
with outward normals, joined into one mesh (frame M, origin at the fragments' volume
centroid); its pose lies within the beam; its lighting, sensor and camera (at the apex,
or away from it with a depth image) are drawn too. Nothing here looks at the study's or
the tests' scenes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: fragment kinds a target is built from
KINDS = ("box", "panel", "cylinder", "truss")
#: fragments per target, inclusive range
N_PARTS = (1, 5)
#: CoM distance from the apex along z_T, metres
RANGE_Z_M = (4.0, 12.0)
#: CoM's lateral distance from the beam axis, share of the cone's radius tan(alpha0) z
LATERAL_SHARE = 0.6
#: chance of a sun (else uniform lighting), and the sun's ambient level range
P_SUN = 0.5
AMBIENT = (0.02, 0.3)
#: sensor ranges: PSF sigma (px), read noise and stray light (shares of full scale)
PSF_PX = (0.0, 1.5)
NOISE = (0.0, 0.02)
BACKGROUND = (0.0, 0.08)
GRADIENT = (0.0, 0.05)
BITS = (8, 12, 16)
#: chance of a camera away from the apex, its lateral distance (m) and depth noise (m)
P_OFFSET = 0.3
OFFSET_M = (0.2, 1.5)
DEPTH_NOISE_M = (0.0, 0.01)
#: facets around a cylinder and a truss bar (keeps method 1's ray visibility quick)
SECTIONS = {"cylinder": 24, "truss": 8}


@dataclass(frozen=True)
class Part:
    """One fragment: kind, extents (m: box/panel sides, or cylinder/bar radius and
    length), centre (m, frame M before centring) and rotation (3, 3) from its own axes."""

    kind: str
    extents_m: tuple
    centre_m: tuple
    R: tuple


@dataclass(frozen=True)
class Scene:
    """A drawn scene: what ``run.run_scene`` renders and estimates.

    seed, index : what it was drawn from. size_px : image side. parts : the fragments.
    pose : ``study.Pose``. lighting : ``render.images.Lighting``. sensor :
    ``render.sensor.Sensor``. camera_T : camera centre (3,) m in T, or None at the apex.
    depth : ``render.sensor.DepthSensor`` for a camera away from the apex, else None.
    range_only : that camera reports one range (the CoM's along its axis: ``run.com_range_m``)
    instead of its depth image.
    """

    seed: int
    index: int
    size_px: int
    parts: tuple
    pose: object
    lighting: object
    sensor: object
    camera_T: tuple | None
    depth: object
    range_only: bool = False

    def target(self):
        """The composite mesh as a ``render.targets.Target`` (closed, outward, not convex)."""
        return build_target(self.parts, f"scene {self.seed}:{self.index}")

    def camera(self, alpha0_deg: float):
        """The scene's ``Camera``: the validation camera at the apex, or ``offset_camera``."""
        from ibs_force.study import offset_camera, validation_camera

        if self.camera_T is None:
            return validation_camera(self.size_px, alpha0_deg)
        return offset_camera(self.size_px, alpha0_deg, self.camera_T, self.pose.com_T)

    def describe(self) -> dict:
        """The scene as plain numbers and words (a JSON row's ``scene``)."""
        lt, s = self.lighting, self.sensor
        return {
            "parts": [p.kind for p in self.parts],
            "com_T_m": list(self.pose.com_T),
            "angles_deg": list(self.pose.angles_deg),
            "lighting": lt.mode if lt.mode == "uniform" else f"sun, ambient {lt.ambient:.3f}",
            "sun_dir_T": list(lt.sun_dir_T) if lt.mode == "sun" else None,
            "psf_sigma_px": s.psf_sigma_px,
            "noise": s.noise,
            "background": s.background,
            "gradient": s.gradient,
            "bits": s.bits,
            "camera_T_m": None if self.camera_T is None else list(self.camera_T),
            "depth_noise_m": None if self.depth is None else self.depth.noise_m,
            "range_only": self.range_only,
        }


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (3, 3) (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _part(rng: np.random.Generator, kind: str, scale_m: float, anchor: np.ndarray) -> Part:
    """One fragment of ``kind`` about ``scale_m`` across, near ``anchor`` (m)."""
    if kind == "box":
        ext = scale_m * rng.uniform(0.2, 0.7, 3)
    elif kind == "panel":
        ext = np.array([scale_m * rng.uniform(0.4, 1.2), scale_m * rng.uniform(0.2, 0.6), rng.uniform(0.01, 0.05)])
    elif kind == "cylinder":
        ext = np.array([scale_m * rng.uniform(0.1, 0.35), scale_m * rng.uniform(0.2, 0.9)])
    else:  # truss bar: thin and long
        ext = np.array([rng.uniform(0.01, 0.04), scale_m * rng.uniform(0.4, 1.2)])
    centre = anchor + rng.normal(scale=0.35 * scale_m, size=3)
    return Part(kind, tuple(map(float, ext)), tuple(map(float, centre)), tuple(map(tuple, _rotation(rng))))


def _part_mesh(p: Part):
    """A fragment's trimesh in frame M (before centring): closed, outward normals."""
    import trimesh

    if p.kind in ("box", "panel"):
        tm = trimesh.creation.box(extents=p.extents_m)
    else:
        r, h = p.extents_m
        tm = trimesh.creation.cylinder(radius=r, height=h, sections=SECTIONS[p.kind])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(p.R), p.centre_m
    tm.apply_transform(T)
    return tm


def build_target(parts, name: str = "composite"):
    """Fragments -> one ``Target`` (frame M at their volume-weighted centroid). Every
    fragment is closed and outward and the apex lies outside all of them, so a ray's first
    hit is always a face's outer side (``outward=True``), even where fragments overlap."""
    from ibs_force.render.targets import Target

    meshes = [_part_mesh(p) for p in parts]
    vols = np.array([m.volume for m in meshes])
    com = (vols[:, None] * np.array([m.center_mass for m in meshes])).sum(0) / vols.sum()
    V, F, off = [], [], 0
    for m in meshes:
        V.append(np.asarray(m.vertices) - com)
        F.append(np.asarray(m.faces) + off)
        off += len(m.vertices)
    return Target(name, np.vstack(V), np.vstack(F).astype(np.int64), convex=False, outward=True)


def _lighting(rng: np.random.Generator):
    from ibs_force.render.images import Lighting

    level = float(rng.uniform(0.4, 1.0))
    if rng.random() < P_SUN:
        sun = rng.normal(size=3)
        return Lighting("sun", level, tuple(map(float, sun)), float(rng.uniform(*AMBIENT)))
    return Lighting("uniform", level)


def _sensor(rng: np.random.Generator):
    from ibs_force.render.sensor import Sensor

    return Sensor(
        psf_sigma_px=float(rng.uniform(*PSF_PX)),
        noise=float(rng.uniform(*NOISE)),
        background=float(rng.uniform(*BACKGROUND)) if rng.random() < 0.5 else 0.0,
        gradient=float(rng.uniform(*GRADIENT)) if rng.random() < 0.3 else 0.0,
        gradient_deg=float(rng.uniform(0, 360)),
        bits=int(rng.choice(BITS)),
        seed=int(rng.integers(0, 2**31)),
    )


def _camera(rng: np.random.Generator, com_z_m: float):
    """(camera centre (3,) m in T or None, DepthSensor or None)."""
    from ibs_force.render.sensor import DepthSensor

    if rng.random() >= P_OFFSET:
        return None, None
    r, t = rng.uniform(*OFFSET_M), rng.uniform(0, 2 * np.pi)
    c_T = (float(r * np.cos(t)), float(r * np.sin(t)), float(rng.uniform(-0.3, min(0.5, 0.3 * com_z_m))))
    depth = DepthSensor(
        noise_m=float(rng.uniform(*DEPTH_NOISE_M)), step_m=float(rng.choice([0.0, 0.001])), seed=int(rng.integers(1e9))
    )
    return c_T, depth


def draw_scene(seed: int, index: int, size_px: int = 512, alpha0_deg: float = 7.0, range_only: bool = False) -> Scene:
    """Scene ``index`` of ``seed`` at ``size_px`` (the same scene for any size). The pose
    puts the CoM within ``LATERAL_SHARE`` of the beam's radius (half-angle ``alpha0_deg``)
    at ``RANGE_Z_M`` from the apex, the target's size from a third to twice that radius.
    ``range_only``: a camera away from the apex reports one range instead of its depth
    image (the same scene otherwise; nothing changes at the apex)."""
    from ibs_force.study import Pose

    rng = np.random.default_rng((int(seed), int(index)))
    z = float(rng.uniform(*RANGE_Z_M))
    radius = z * math.tan(math.radians(alpha0_deg))
    scale = radius * float(rng.uniform(0.33, 2.0))
    parts, anchor = [], np.zeros(3)
    for _ in range(int(rng.integers(N_PARTS[0], N_PARTS[1] + 1))):
        p = _part(rng, str(rng.choice(KINDS)), scale, anchor)
        parts.append(p)
        anchor = np.asarray(p.centre_m)  # the next fragment hangs off this one
    rho, phi = LATERAL_SHARE * radius * math.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
    pose = Pose(
        (float(rho * math.cos(phi)), float(rho * math.sin(phi)), z), tuple(map(float, rng.uniform(-180, 180, 3)))
    )
    lighting, sensor = _lighting(rng), _sensor(rng)
    camera_T, depth = _camera(rng, z)
    return Scene(
        int(seed),
        int(index),
        int(size_px),
        tuple(parts),
        pose,
        lighting,
        sensor,
        camera_T,
        depth,
        bool(range_only and camera_T is not None),
    )
