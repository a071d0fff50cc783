"""A rendered sequence of a tumbling target: its frames, depth images and truth.

Each frame is rendered at its time ``k / fps`` (``motion.Tumble``); the truth table holds,
per frame, the time, the pose (CoM in T, attitude quaternion R_T_from_M), the angular
velocity (frame T) and method 1's mesh-truth force and torque about the true CoM (frame
T). Each frame's sensor noise and depth noise are new draws (their seeds stepped by the
frame's index), as a camera's are. A glint, a saturated specular flash blooming over the
target's edge, can be put into chosen frames (``add_glint``): the tracker must find and
leave them out.

On disk (``sequence_files``): ``frames/frame_NNNN.png``, ``depth/frame_NNNN.npy`` (float32
metres, NaN: no return), ``camera.json`` and ``truth.csv`` (or ``.parquet``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ibs_force.tracking.motion import R_to_quat, Tumble

#: a glint's radius, pixels, and where it sits: on the silhouette's edge, so that its
#: blooming adds to the outline
GLINT_RADIUS_PX = 5


@dataclass
class Sequence:
    """A rendered run: ``images`` (n of (h, w)), ``depths`` (n of (h, w) float32 metres, or
    None), the ``camera``, ``fps`` (frames per second) and ``truth`` (column name -> (n,)
    array, see the module docstring)."""

    images: list
    depths: list | None
    camera: object
    fps: float
    truth: dict = field(default_factory=dict)


def box_target(extents=(2.0, 1.2, 0.7), cell: float = 0.1):
    """A closed box of ``extents`` (3,) m about its centre (its CoM), faces subdivided to
    edges of at most ``cell`` m (method 1's quadrature is per face): a convex target
    without symmetry axes, so that its turning shows in depth images."""
    import trimesh

    from ibs_force.render.targets import Target

    V, F = trimesh.remesh.subdivide_to_size(*_box(extents), max_edge=cell)
    return Target("box", np.asarray(V, float), np.asarray(F, np.int64), convex=True, outward=True)


def _box(extents):
    import trimesh

    tm = trimesh.creation.box(extents=extents)
    return tm.vertices, tm.faces


def add_glint(img: np.ndarray, radius_px: float = GLINT_RADIUS_PX) -> np.ndarray:
    """A copy of ``img`` (h, w) with a saturated disc of ``radius_px`` on the target's
    edge, at its edge pixel nearest the image centre (where, for a camera at the apex, the
    beam's axis is: an edge there moves the force). The target: pixels above the mid level
    between the image's least and largest value."""
    full = np.iinfo(img.dtype).max if np.issubdtype(img.dtype, np.integer) else 1.0
    mask = img > (float(img.min()) + float(img.max())) / 2
    inner = mask.copy()
    inner[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    rows, cols = np.nonzero(mask & ~inner)
    if len(rows) == 0:
        raise ValueError("no target edge in the frame to put a glint on")
    h, w = img.shape[:2]
    j = int(np.argmin((rows - (h - 1) / 2) ** 2 + (cols - (w - 1) / 2) ** 2))
    v, u = np.ogrid[:h, :w]
    out = img.copy()
    out[(v - rows[j]) ** 2 + (u - cols[j]) ** 2 <= radius_px**2] = full
    return out


def render_sequence(target, motion: Tumble, camera, n_frames: int, fps: float, *, progress=None, **kw) -> Sequence:
    """Render ``n_frames`` of ``target`` moving by ``motion`` through ``camera`` at ``fps``.

    Parameters
    ----------
    target : render.targets.Target
    motion : Tumble
    camera : Camera
    n_frames : int
    fps : float
        Frames per second; frame k is at t = k / fps seconds.
    progress : callable, optional
        Called once per frame rendered.
    **kw
        ``thruster``, ``sensor``, ``depth``, ``lighting``, ``glints``, ``supersample``:
        see ``frames``.

    Returns
    -------
    Sequence
    """
    images, depths = [], [] if kw.get("depth") is not None else None

    def keep(k, img, z):
        images.append(img)
        if depths is not None:
            depths.append(z)
        if progress is not None:
            progress()

    truth = each_frame(frames(target, motion, camera, n_frames, fps, **kw), keep)
    return Sequence(images, depths, camera, float(fps), truth)


def each_frame(gen, on_frame):
    """``on_frame(k, image, depth)`` for each frame k of a ``frames`` generator, in order;
    returns the generator's truth table."""
    k = 0
    while True:
        try:
            img, z = next(gen)
        except StopIteration as stop:
            return stop.value
        on_frame(k, img, z)
        k += 1


def frames(
    target,
    motion: Tumble,
    camera,
    n_frames: int,
    fps: float,
    *,
    thruster=None,
    sensor=None,
    depth=None,
    lighting=None,
    glints=(),
    supersample: int = 4,
):
    """The frames of ``render_sequence`` one at a time (a long run need not be held in
    memory): yields (image (h, w), depth image (h, w) float32 metres or None) per frame,
    and returns the truth table (``truth_columns``, with the ``glint`` column).

    thruster : Thruster, optional
        For the truth (method 1); default the study's.
    sensor : render.sensor.Sensor, optional
    depth : render.sensor.DepthSensor, optional
        With it, a depth image per frame.
    lighting : render.images.Lighting, optional
        Default uniform.
    glints : iterable of int
        Frames given a glint (``add_glint``); marked in the truth's ``glint`` column.
    supersample : int
        The renderer's sub-samples per pixel along each axis.
    """
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.images import render_target
    from ibs_force.render.sensor import Sensor
    from ibs_force.render.targets import method1

    if n_frames < 1 or not (fps > 0 and np.isfinite(fps)):
        raise ValueError("a sequence needs at least 1 frame and a positive, finite fps")
    glints = {int(g) for g in glints}
    if any(not 0 <= g < n_frames for g in glints):
        raise ValueError(f"glint frames must lie in 0-{n_frames - 1}")
    th, sensor = thruster or Thruster(), sensor or Sensor()
    t_s = np.arange(n_frames) / fps
    R, com_T, omega_T = motion.states(t_s)
    F, T = [], []
    light = {} if lighting is None else {"lighting": lighting}
    for k, pose in enumerate(motion.poses(t_s)):
        # each frame's noise its own draw: the sensors' seeds stepped by the frame's index
        sens = replace(sensor, seed=sensor.seed + k)
        dep = None if depth is None else replace(depth, seed=depth.seed + k)
        img = render_target(target, pose, camera, supersample=supersample, sensor=sens, depth=dep, **light)
        img, z = img if depth is not None else (img, None)
        m1 = method1(th, target, pose)
        F.append(m1.force_N)
        T.append(m1.torque_Nm)
        yield (add_glint(img) if k in glints else img), z
    truth = truth_columns(t_s, com_T, R, omega_T, np.array(F), np.array(T))
    truth["glint"] = np.array([int(k in glints) for k in range(n_frames)])
    return truth


def truth_columns(t_s, com_T, R, omega_T, force_N, torque_Nm) -> dict:
    """The truth table's columns (name -> (n,) array) from times (n,) s, CoMs (n, 3) m,
    attitudes (n, 3, 3), angular velocities (n, 3) rad/s, forces (n, 3) N and torques
    (n, 3) N m about the CoM, all frame T."""
    q = np.array([R_to_quat(r) for r in R])
    cols = {"frame": np.arange(len(t_s)), "time_s": np.asarray(t_s, float)}
    for i, a in enumerate("xyz"):
        cols[f"com_{a}_T_m"] = com_T[:, i]
    for i, a in enumerate("wxyz"):
        cols[f"q_{a}"] = q[:, i]
    for name, arr in (("omega_{}_T_rad_s", omega_T), ("force_{}_N", force_N), ("torque_{}_Nm", torque_Nm)):
        for i, a in enumerate("xyz"):
            cols[name.format(a)] = arr[:, i]
    return cols


def truth_arrays(truth: dict, name: str) -> np.ndarray:
    """A vector column group of a truth table as (n, 3): ``name`` is e.g. "force_{}_N"."""
    return np.stack([np.asarray(truth[name.format(a)], float) for a in "xyz"], axis=1)


def frame_files(k: int, img: np.ndarray, depth_m, out_dir) -> dict:
    """{path: bytes} of frame k's files under ``out_dir``: ``frames/frame_NNNN.png`` and,
    with a depth image, ``depth/frame_NNNN.npy``."""
    from pathlib import Path

    from ibs_force.outputs import depth_bytes, png_bytes

    out = Path(out_dir)
    files = {out / "frames" / f"frame_{k:04d}.png": png_bytes(img)}
    if depth_m is not None:
        p = out / "depth" / f"frame_{k:04d}.npy"
        files[p] = depth_bytes(depth_m, p)
    return files


def sequence_files(seq: Sequence, out_dir, table: str = "truth.csv") -> dict:
    """{path: bytes} of a sequence's files under ``out_dir`` (see the module docstring),
    for ``outputs.write_all``."""
    from pathlib import Path

    from ibs_force.estimator.camera import camera_bytes
    from ibs_force.tracking.table import table_bytes

    out = Path(out_dir)
    files = {out / "camera.json": camera_bytes(seq.camera), out / table: table_bytes(seq.truth, table)}
    for k, img in enumerate(seq.images):
        files.update(frame_files(k, img, None if seq.depths is None else seq.depths[k], out))
    return files
