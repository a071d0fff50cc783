"""``ibs-force bench``'s figure for ``ibs_force.track``: its own cost per 1024 px frame,
beyond the per-frame estimates, with depth images (``track_ms_per_frame``, issue #24's
goal: at most 10 ms).

The run is the worked example's scene (``tracking.scenes.envisat_scene``: 1024 px frames
through a real camera 0.5 m beside the apex, a depth image per frame, under the sun) spun
``TRACK_SPEEDUP`` times as fast, so that a short run turns the body far enough for its
depth images to fix its CoM: the whole depth path (registration, spin, CoM, torque about
it) is timed, not only the smoother. The figure is ``track``'s own clock
(``TrackResult.summary["timings_ms"]["track_per_frame"]``: everything after the
per-frame estimates), the median over repeated runs after one warm-up run.
"""

from __future__ import annotations

import numpy as np

#: frames of the run: with ``--quick`` and without
TRACK_FRAMES = {True: 30, False: 100}
#: the timed runs after the warm-up: with ``--quick`` and without
TRACK_REPEAT = {True: 1, False: 3}
#: the worked example's body rates times this (its spin period over it): a run of
#: TRACK_FRAMES turns the body by tens of degrees, enough to fix its CoM
TRACK_SPEEDUP = 10.0
#: the renderer's sub-samples per pixel along each axis: the frames only feed the timing,
#: and the scene's 1024 px renders are the bench's slowest part
TRACK_SUPERSAMPLE = 2


def track_scene(n_frames: int):
    """The bench's ``tracking.scenes.Scene`` (see the module docstring): ``n_frames`` of
    1024 px."""
    from dataclasses import replace

    from ibs_force.tracking.scenes import envisat_scene

    sc = envisat_scene(1024, n_frames)
    omega_M = tuple(float(w) * TRACK_SPEEDUP for w in sc.motion.omega0_M)
    return replace(sc, motion=replace(sc.motion, omega0_M=omega_M))


def track_frames(scene) -> tuple:
    """The scene's frames rendered (``tracking.sequence.frames``): (images, depth images),
    each a list of ``scene.n_frames`` (h, w) arrays."""
    from ibs_force.tracking.sequence import each_frame, frames

    images, depths = [], []

    def keep(_k, img, z):
        images.append(img)
        depths.append(z)

    gen = frames(
        scene.body.target, scene.motion, scene.camera, scene.n_frames, scene.fps, thruster=scene.thruster,
        sensor=scene.sensor, depth=scene.depth, lighting=scene.lighting, supersample=TRACK_SUPERSAMPLE,
    )  # fmt: skip
    each_frame(gen, keep)
    return images, depths


def track_figures(images: list, depths: list, camera, fps: float, repeat: int = 1) -> dict:
    """``ibs_force.track`` over ``images`` with their ``depths`` (lists of (h, w) arrays)
    through ``camera`` at ``fps``: once to warm up, then ``repeat`` times. Returns
    ``track_ms_per_frame``, the median of its own cost per frame beyond the per-frame
    estimates, ms, and ``track_frames``. RuntimeError if the depth images fixed no CoM
    (then the depth path was not timed in full)."""
    from ibs_force.tracking import track

    track(images, camera, fps, depth=depths)
    ms = []
    for _ in range(max(1, int(repeat))):
        res = track(images, camera, fps, depth=depths)
        if "com_T_m" not in res.summary:
            raise RuntimeError(f"bench track: the depth images fixed no CoM: {'; '.join(res.summary['warnings'])}")
        ms.append(res.summary["timings_ms"]["track_per_frame"])
    return {"track_ms_per_frame": float(np.median(ms)), "track_frames": len(images)}


def bench_track(quick: bool = False) -> dict:
    """The bench's figures for ``track`` (see the module docstring), ``--quick``: a
    shorter run, timed once."""
    sc = track_scene(TRACK_FRAMES[bool(quick)])
    images, depths = track_frames(sc)
    return track_figures(images, depths, sc.camera, sc.fps, TRACK_REPEAT[bool(quick)])
