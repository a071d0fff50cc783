"""A rendered sequence of a tumbling target: its frames, depth images and truth.

Each frame is rendered at its time ``k / fps`` (``motion.Tumble``); the truth table holds,
per frame, the time, the pose (CoM in T, attitude quaternion R_T_from_M), the angular
velocity (frame T) and method 1's mesh-truth force and torque about the true CoM (frame
T). Each frame's sensor noise and depth noise are new draws (their seeds stepped by the
frame's index), as a camera's are. A glint, a saturated specular flash blooming over the
target's edge, can be put into chosen frames (``add_glint``): the tracker must find and
leave them out.

The body's own motion smears a frame over its exposure (``exposure_s`` > 0, a global
shutter opening at the frame's time ``k / fps``): the frame is the mean, in linear
radiance and coverage and before the sensor's blur, noise and quantisation, of sub-frames
at the poses (attitude and drift) of the exposure's equal parts' mid-times
(``subframe_times``), so the noise is drawn once per frame, as a sensor's is. Its truth
row then refers to the exposure's mid-time ``k / fps + exposure_s / 2`` (the ``time_s``
column says so), the time that the smeared outline centres on; the depth image is the
one at that time (a time-of-flight camera integrates over its own, shorter, time).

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
        ``thruster``, ``sensor``, ``depth``, ``lighting``, ``glints``, ``supersample``,
        ``exposure_s``: see ``frames``.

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
    exposure_s: float = 0.0,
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
    exposure_s : float
        The exposure, seconds, 0 to 1 / fps (0: each frame at its instant). Above 0, each
        frame is smeared by the body's motion over [k / fps, k / fps + exposure_s]
        (``exposures``, ``exposed_image``), its truth is at mid-exposure and the table
        adds the columns ``exposure_s`` and ``subframes`` (see the module docstring).
    """
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.sensor import Sensor
    from ibs_force.render.targets import method1

    glints = _checked_glints(n_frames, fps, glints, exposure_s)
    th, sensor = thruster or Thruster(), sensor or Sensor()
    ex = exposures(target, motion, camera, np.arange(n_frames) / fps, exposure_s)
    F, T = [], []
    for k in range(n_frames):
        # each frame's noise its own draw: the sensors' seeds stepped by the frame's index
        sens = replace(sensor, seed=sensor.seed + k)
        dep = None if depth is None else replace(depth, seed=depth.seed + k)
        poses = ex.poses(k)
        img, z = exposed_image(target, poses, camera, sens, dep, supersample=supersample, lighting=lighting)
        m1 = method1(th, target, poses[len(poses) // 2])  # the truth at mid-exposure
        F.append(m1.force_N)
        T.append(m1.torque_Nm)
        yield (add_glint(img) if k in glints else img), z
    mid = ex.mid
    truth = truth_columns(ex.t_s[mid], ex.com_T[mid], ex.R[mid], ex.omega_T[mid], np.array(F), np.array(T))
    truth["glint"] = np.array([int(k in glints) for k in range(n_frames)])
    if exposure_s > 0:
        truth["exposure_s"] = np.full(n_frames, float(exposure_s))
        truth["subframes"] = ex.counts.copy()
    return truth


def _checked_glints(n_frames: int, fps: float, glints, exposure_s: float) -> set:
    """The glint frames as a set, ``frames``' arguments checked (ValueError)."""
    if n_frames < 1 or not (fps > 0 and np.isfinite(fps)):
        raise ValueError("a sequence needs at least 1 frame and a positive, finite fps")
    check_exposure(exposure_s, fps)
    return checked_glints(glints, n_frames)


def check_exposure(exposure_s: float, fps: float) -> None:
    """ValueError unless the exposure exposure_s, seconds, lies in [0, 1 / fps] (fps:
    frames per second, positive and finite)."""
    if not (np.isfinite(exposure_s) and 0 <= exposure_s <= 1.0 / fps):
        raise ValueError(f"the exposure must lie in [0, 1 / fps] = [0, {1.0 / fps:g}] s, got {exposure_s!r}")


def checked_glints(glints, n_frames: int) -> set:
    """The glint frames (iterable of int) as a set; ValueError unless each is one of the
    n_frames frames, 0 to n_frames - 1."""
    glints = {int(g) for g in glints}
    if any(not 0 <= g < n_frames for g in glints):
        raise ValueError(f"glint frames must lie in 0-{n_frames - 1}")
    return glints


#: the largest step, pixels, of the target's outline between two sub-frames of an
#: exposure (``subframe_counts``): below the area-coverage edge's own one-pixel ramp, so
#: that their mean is a smooth smear, not a stack of copies
SUBFRAME_STEP_PX = 0.5
#: at most this many sub-frames per frame (each a full render; odd, as every count is):
#: a faster smear is sampled more coarsely than SUBFRAME_STEP_PX
SUBFRAMES_MAX = 63
#: the equal parts of an exposure over which each vertex's image path is measured
#: (``subframe_counts``): chords of an arc of a few degrees each
PATH_STEPS = 8


@dataclass(frozen=True)
class Exposures:
    """The poses a run's frames are rendered at, every sub-frame of every frame in order:
    times ``t_s`` (m,) s, attitudes ``R`` (m, 3, 3) R_T_from_M, CoMs ``com_T`` (m, 3) m
    and angular velocities ``omega_T`` (m, 3) rad/s, frame T; ``counts`` (n,), each
    frame's number of sub-frames (odd: its middle one is at mid-exposure)."""

    t_s: np.ndarray
    R: np.ndarray
    com_T: np.ndarray
    omega_T: np.ndarray
    counts: np.ndarray

    @property
    def first(self) -> np.ndarray:
        """Each frame's first sub-frame's index (n,)."""
        return np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(int)

    @property
    def mid(self) -> np.ndarray:
        """Each frame's middle sub-frame's index (n,): the frame's truth."""
        return self.first + self.counts // 2

    def poses(self, k: int) -> list:
        """Frame k's sub-frames' ``motion.BodyPose``, in time order."""
        from ibs_force.tracking.motion import BodyPose

        i = int(self.first[k])
        return [BodyPose(tuple(self.com_T[j]), self.R[j]) for j in range(i, i + int(self.counts[k]))]


def exposures(target, motion: Tumble, camera, t_s: np.ndarray, exposure_s: float) -> Exposures:
    """Each frame's sub-frames over its exposure [t, t + exposure_s] (t of ``t_s`` (n,) s,
    the frames' times, 1 / fps or more apart): ``subframe_counts(...)[k]`` of them at the
    mid-times of the exposure's equal parts (a box-shaped shutter, sampled by the midpoint
    rule), the middle one at t + exposure_s / 2. With ``exposure_s`` 0, one per frame at
    its time."""
    t_s = np.asarray(t_s, float)
    if exposure_s == 0:
        counts = np.ones(len(t_s), int)
        t_sub = t_s
    else:
        counts = subframe_counts(target, motion, camera, t_s, exposure_s)
        t_sub = np.concatenate([t + exposure_s * (np.arange(m) + 0.5) / m for t, m in zip(t_s, counts)])
    R, com_T, omega_T = motion.states(t_sub)
    return Exposures(t_sub, R, com_T, omega_T, counts)


def subframe_counts(target, motion: Tumble, camera, t_s: np.ndarray, exposure_s: float) -> np.ndarray:
    """The number of sub-frames (n,) int of each frame's exposure [t, t + exposure_s], t of
    ``t_s`` (n,) s: the smallest odd count whose neighbours lie at most SUBFRAME_STEP_PX
    apart along the image path of the target's fastest vertex (its path length over the
    exposure, measured by PATH_STEPS chords, over the count), at most SUBFRAMES_MAX. The
    path is the pinhole one (a lens's distortion changes it by its local scale) and bounds
    the outline's: the outline moves, across itself, as the surface point on it does."""
    from ibs_force.estimator.camera import T_to_pixels

    n = len(t_s)
    t_path = (np.asarray(t_s, float)[:, None] + exposure_s * np.arange(PATH_STEPS + 1) / PATH_STEPS).ravel()
    t_u, inv = np.unique(t_path, return_inverse=True)  # one frame's end may be the next one's start
    R, com_T, _ = motion.states(t_u)
    R, com_T = R[inv].reshape(n, PATH_STEPS + 1, 3, 3), com_T[inv].reshape(n, PATH_STEPS + 1, 3)
    counts = np.empty(n, int)
    for k in range(n):
        p_T = com_T[k][:, None, :] + np.einsum("pij,vj->pvi", R[k], target.V_M)  # (steps + 1, vertices, 3)
        uv_px = T_to_pixels(camera, p_T, distort=False)
        path_px = np.linalg.norm(np.diff(uv_px, axis=0), axis=2).sum(axis=0).max()
        m = max(1, int(np.ceil(path_px / SUBFRAME_STEP_PX)))
        counts[k] = m + 1 - m % 2
    return np.minimum(counts, SUBFRAMES_MAX)


def exposed_image(target, poses: list, camera, sensor, depth=None, *, supersample: int = 4, lighting=None):
    """The image of ``target`` moving through ``poses`` (an odd number of
    ``motion.BodyPose``, evenly spread in time over one exposure) through ``camera``: the
    mean of their rendered radiance and coverage (``render.images.target_layers``: linear,
    before the sensor), exposed once through ``sensor`` (``render.images.expose_layers``:
    blur, noise, quantisation), (h, w) uint8 or uint16. With ``depth``
    (``render.sensor.DepthSensor``), (image, the middle pose's depth image (h, w) float32
    metres, NaN: no return); else (image, None). One pose: ``render.images.render_target``'s
    image, bit for bit."""
    from ibs_force.render.images import Lighting, expose_layers, target_layers
    from ibs_force.render.sensor import depth_readout

    light = Lighting() if lighting is None else lighting
    mid, acc, z = len(poses) // 2, None, None
    for j, pose in enumerate(poses):
        lay = target_layers(target, pose, camera, supersample, light, with_depth=depth is not None and j == mid)
        if lay.shape[2] == 4:
            z = depth_readout(lay[..., 2], lay[..., 3], depth)
        acc = lay[..., :2] if len(poses) == 1 else lay[..., :2].astype(np.float64) + (0.0 if acc is None else acc)
    layers = acc if len(poses) == 1 else (acc / len(poses)).astype(np.float32)
    return expose_layers(layers, sensor), z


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
