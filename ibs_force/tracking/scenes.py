"""Scenes of a tumbling target to track: the worked example and held-back random ones.

A ``Scene`` is everything a sequence is rendered from: the body (``bodies``), its motion,
the camera, the sensors, the lighting, the beam, the frame rate and count.

``envisat_scene``: the worked example. Envisat's layout at ``ENVISAT_SCALE`` (its bus
2 x 0.9 x 0.8 m, its array 2.8 x 1 m), at ``ENVISAT_RANGE_M``: there the beam's cut cone
holds the whole body at any attitude, and it looks as the full-size Envisat does from five
times as far; a spin period of ``ENVISAT_PERIOD_S`` (Envisat's in 2013), the body rates off
every principal axis, so that Euler's equations make it nutate; a camera
``ENVISAT_OFFSET_T_M`` beside the apex with a depth image per frame, through
``Sensor.real_camera()``, under the sun.

``random_scene(seed)``: a scene drawn at random (``numpy.random.default_rng(seed)``): a
body of a bus and panels or booms, its size and range, attitude, body rates and drift, the
beam's divergence, a camera at the apex or beside it, the sensor's blur, noise and bits,
the lighting and the depth noise. Its ranges are set here, once; the figures measured on
such scenes are what the tracker does on scenes nobody designed for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the worked example's scale on Envisat's layout (``bodies.ENVISAT_PARTS_M``), its CoM's
#: range at t = 0 (m, frame T: the beam's cut cone holds the body's farthest vertex, at any
#: attitude, with room for the drift), spin period (s), frame rate (1/s), and the camera's
#: place (m, frame T) and the depth sensor's noise (1 sigma, m)
ENVISAT_SCALE = 0.2
ENVISAT_RANGE_M = 45.0
ENVISAT_PERIOD_S = 135.0
ENVISAT_FPS = 10.0
ENVISAT_OFFSET_T_M = (0.5, 0.0, 0.0)
ENVISAT_DEPTH_NOISE_M = 0.01
#: the body rates' direction at t = 0 (frame M: mostly about the largest moment's axis,
#: a third off it: a wide nutation) and the CoM's drift (m/s, frame T)
ENVISAT_OMEGA_DIR_M = (0.3, 0.25, 0.92)
ENVISAT_DRIFT_T = (0.002, -0.001, 0.003)
#: the share of the cut cone's radius, at the body's nearest, a random body may reach
FILL = 0.85


@dataclass(frozen=True)
class Scene:
    """What a sequence is rendered from: ``body`` (``bodies.Body``), ``motion``
    (``motion.Tumble``), ``camera``, ``sensor`` (``render.sensor.Sensor``), ``depth``
    (``render.sensor.DepthSensor`` or None), ``lighting`` (``render.images.Lighting``),
    ``thruster``, ``fps`` and ``n_frames``."""

    name: str
    body: object
    motion: object
    camera: object
    sensor: object
    depth: object
    lighting: object
    thruster: object
    fps: float
    n_frames: int


def _camera(size_px: int, th, offset_T, com_T, radius_m: float):
    from ibs_force.study import offset_camera, validation_camera

    if offset_T is None:
        return validation_camera(size_px, th.alpha0_deg)
    return offset_camera(size_px, th.alpha0_deg, offset_T, com_T, depth_span_m=radius_m + 0.5)


def envisat_scene(size_px: int = 1024, n_frames: int | None = None) -> Scene:
    """The worked example (see the module docstring): ``size_px`` square frames, one
    period (``ENVISAT_PERIOD_S`` x ``ENVISAT_FPS`` frames) unless ``n_frames``."""
    from ibs_force.estimator.frames import R_T_from_M_krylov
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.images import Lighting
    from ibs_force.render.sensor import DepthSensor, Sensor
    from ibs_force.tracking.bodies import envisat
    from ibs_force.tracking.motion import Tumble

    body = envisat(ENVISAT_SCALE)
    th = Thruster()
    com0 = (0.0, 0.0, ENVISAT_RANGE_M)
    w = np.asarray(ENVISAT_OMEGA_DIR_M, float)
    w *= 2 * math.pi / ENVISAT_PERIOD_S / np.linalg.norm(w)
    motion = Tumble(body.I_M, R_T_from_M_krylov(20, 30, 10), tuple(w), com0, ENVISAT_DRIFT_T)
    return Scene(
        "envisat",
        body,
        motion,
        _camera(size_px, th, ENVISAT_OFFSET_T_M, com0, body.radius_m),
        Sensor.real_camera(),
        DepthSensor(noise_m=ENVISAT_DEPTH_NOISE_M),
        Lighting("sun", sun_dir_T=(1.0, -0.5, 1.0), ambient=0.3),
        th,
        ENVISAT_FPS,
        n_frames or int(round(ENVISAT_PERIOD_S * ENVISAT_FPS)),
    )


def random_scene(seed: int, size_px: int = 256, n_frames: int = 30, fps: float = 10.0) -> Scene:
    """A scene drawn from ``seed`` (see the module docstring): ``n_frames`` of
    ``size_px`` square at ``fps``."""
    from scipy.spatial.transform import Rotation

    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.images import Lighting
    from ibs_force.render.sensor import DepthSensor, Sensor
    from ibs_force.tracking.bodies import random_body
    from ibs_force.tracking.motion import Tumble

    rng = np.random.default_rng(seed)
    th = Thruster(alpha0_deg=float(rng.uniform(5.0, 15.0)))
    body = random_body(rng, float(rng.uniform(0.5, 3.0)))
    r = body.radius_m
    z_fit = r + r / (FILL * th.tan_a0)  # the nearest vertex at the cone's radius times FILL
    com0 = np.array([0.0, 0.0, z_fit * rng.uniform(1.05, 1.5)])
    com0[:2] = rng.uniform(-0.5, 0.5, 2) * (1 - FILL) * (com0[2] - r) * th.tan_a0  # off the axis, within the room
    omega = rng.normal(size=3)
    omega *= 2 * math.pi / rng.uniform(20.0, 300.0) / np.linalg.norm(omega)
    drift = rng.normal(size=3) * rng.uniform(0.0, 0.005)
    motion = Tumble(body.I_M, Rotation.random(random_state=rng).as_matrix(), tuple(omega), tuple(com0), tuple(drift))
    offset = None
    if rng.uniform() < 0.5:
        a = rng.uniform(0, 2 * math.pi)
        offset = tuple(rng.uniform(0.2, 1.0) * np.array([math.cos(a), math.sin(a), 0.0]))
    with_depth = offset is not None or rng.uniform() < 0.5
    sensor = Sensor(
        psf_sigma_px=float(rng.uniform(0.3, 1.0)),
        noise=float(rng.uniform(0.002, 0.01)),
        bits=int(rng.choice([8, 12])),
        seed=int(rng.integers(1 << 30)),
    )
    depth = DepthSensor(noise_m=float(rng.uniform(0.0, 0.015)), seed=int(rng.integers(1 << 30))) if with_depth else None
    if rng.uniform() < 0.5:
        lighting = Lighting("uniform", level=float(rng.uniform(0.5, 0.9)))
    else:
        sun = rng.normal(size=3)
        sun[2] = abs(sun[2])  # from behind the camera's side, mostly: the lit faces seen
        lighting = Lighting("sun", level=float(rng.uniform(0.6, 0.9)), sun_dir_T=tuple(sun),
                            ambient=float(rng.uniform(0.2, 0.4)))  # fmt: skip
    cam = _camera(size_px, th, offset, com0, r)
    return Scene(f"random-{seed}", body, motion, cam, sensor, depth, lighting, th, fps, n_frames)


def render_scene(scene: Scene, glints=(), progress=None):
    """The ``sequence.Sequence`` of a scene (``sequence.render_sequence``)."""
    from ibs_force.tracking.sequence import render_sequence

    return render_sequence(
        scene.body.target,
        scene.motion,
        scene.camera,
        scene.n_frames,
        scene.fps,
        thruster=scene.thruster,
        sensor=scene.sensor,
        depth=scene.depth,
        lighting=scene.lighting,
        glints=glints,
        progress=progress,
    )
