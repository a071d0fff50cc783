"""Off-screen pinhole images with pyrender, headless on the CPU (Mesa EGL).

The image is what a camera would see: a grey target on black space, rendered at
``supersample`` times the resolution and box-filtered so that edge pixels carry their
partial coverage; pyrender's 4-sample multisampling adds to it. Camera axes meet OpenGL's
only in ``estimator.frames.pose_gl_from_cv``; the half pixel between OpenCV's pixel-centre
principal point and pyrender's pixel-corner one only in ``gl_intrinsics``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np

from ibs_force.estimator.camera import Camera
from ibs_force.estimator.frames import check_ahead_of_apex, pose_gl_from_cv
from ibs_force.render.sensor import DepthSensor, Sensor, depth_readout, expose
from ibs_force.study import Pose

#: pyrender 0.1.45 still uses np.infty on some paths; numpy 2 removed it
if not hasattr(np, "infty"):
    np.infty = np.inf


@dataclass(frozen=True)
class Lighting:
    """How the target is lit. uniform: every pixel of the target at ``level`` of full
    scale (default). sun: Lambertian, flat per face, under a sun along ``sun_dir_T`` (the
    direction the light travels, frame T), the dark side at ``ambient`` of ``level`` (no
    cast shadows). The camera's own contribution (blur, background, noise, bits) is
    ``ibs_force.render.sensor.Sensor``."""

    mode: str = "uniform"
    level: float = 0.8
    sun_dir_T: tuple = (1.0, -0.5, 1.0)
    ambient: float = 0.15

    def __post_init__(self):
        if self.mode not in ("uniform", "sun"):
            raise ValueError(f"lighting must be uniform or sun, got {self.mode!r}")
        if not (0 < self.level <= 1 and 0 <= self.ambient < 1):
            raise ValueError("lighting level must lie in (0, 1] and ambient in [0, 1)")
        sun = np.asarray(self.sun_dir_T, float)
        if self.mode == "sun" and not (sun.shape == (3,) and np.all(np.isfinite(sun)) and np.linalg.norm(sun) > 0):
            raise ValueError("the sun's direction must be 3 finite numbers, not all zero")


def gl_intrinsics(K: np.ndarray, scale: int = 1):
    """pyrender IntrinsicsCamera parameters (fx, fy, cx, cy) for an OpenCV K at ``scale``
    times its resolution. pyrender measures cx, cy from pixel corners, OpenCV from pixel
    centres: cx_gl = cx + 1/2 (physics notes §6)."""
    return (K[0, 0] * scale, K[1, 1] * scale, (K[0, 2] + 0.5) * scale, (K[1, 2] + 0.5) * scale)


_RENDERERS: dict = {}


def _renderer(w: int, h: int, multisample: bool = True):
    """An off-screen renderer of w x h pixels (one size is kept, of either kind, per
    thread: a Dask worker may render from several). pyrender always draws into a
    4-sample framebuffer and keeps one sample's depth, not the pixel centre's (physics
    notes §7): the depth renderer (``multisample=False``) gets single-sample buffers
    instead (``_render``), so its depth is the centre's (to 1e-6)."""
    import threading

    import pyrender

    thread = threading.get_ident()  # an EGL context is current in one thread: one set per thread
    key = (w, h, multisample, thread)
    if key not in _RENDERERS:
        mine = [k for k in _RENDERERS if k[3] == thread]
        if any(k[:2] != (w, h) for k in mine):
            # one size at a time (large framebuffers); all of a thread's go together:
            # deleting one ends the EGL display that the others share
            for k in mine:
                del _RENDERERS[k]
        _RENDERERS[key] = pyrender.OffscreenRenderer(w, h)
    return _RENDERERS[key]


def _read_colour_only(self, scene, flags):
    """pyrender 0.1.45's ``Renderer._read_main_framebuffer`` for a colour render whose
    depth nobody reads: the multisampled colour resolved and read, and no depth read and
    linearised (a third of a 4096 x 4096 render's time). Returns (colour, None)."""
    from OpenGL.GL import (
        GL_COLOR_BUFFER_BIT,
        GL_DRAW_FRAMEBUFFER,
        GL_LINEAR,
        GL_READ_FRAMEBUFFER,
        GL_RGB,
        GL_RGBA,
        GL_UNSIGNED_BYTE,
        glBindFramebuffer,
        glBlitFramebuffer,
        glReadPixels,
    )
    from pyrender.constants import RenderFlags

    width, height = self._main_fb_dims[0], self._main_fb_dims[1]
    glBindFramebuffer(GL_READ_FRAMEBUFFER, self._main_fb_ms)
    glBindFramebuffer(GL_DRAW_FRAMEBUFFER, self._main_fb)
    glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL_COLOR_BUFFER_BIT, GL_LINEAR)
    glBindFramebuffer(GL_READ_FRAMEBUFFER, self._main_fb)
    c = 4 if flags & RenderFlags.RGBA else 3
    buf = glReadPixels(0, 0, width, height, GL_RGBA if c == 4 else GL_RGB, GL_UNSIGNED_BYTE)
    return np.flip(np.frombuffer(buf, dtype=np.uint8).reshape((height, width, c)), axis=0), None


def _render(w: int, h: int, scene, flags, multisample: bool = True, colour_only: bool = False):
    """Render ``scene`` with the renderer of w x h pixels (``_renderer``). The single-sample
    renderer allocates its framebuffers (at its first render) with pyrender's own
    ``glRenderbufferStorageMultisample(..., 4, ...)`` calls asked for 0 samples: the call
    is swapped around the render (nothing is stored on the renderer, which would tie it
    in a cycle that the garbage collector frees at a random time, ending the EGL display
    under the others). ``colour_only``: the depth buffer is not read (``_read_colour_only``,
    swapped in around the render the same way)."""
    r = _renderer(w, h, multisample)
    if colour_only:  # depth not read (``_read_colour_only``): the method swapped around the render
        import types

        inner = r._renderer
        inner._read_main_framebuffer = types.MethodType(_read_colour_only, inner)
        try:
            return r.render(scene, flags=flags)
        finally:
            del inner._read_main_framebuffer  # the class's own again
    if multisample:
        return r.render(scene, flags=flags)
    import pyrender.renderer as pr

    orig = pr.glRenderbufferStorageMultisample
    pr.glRenderbufferStorageMultisample = lambda target, samples, fmt, w_, h_: orig(target, 0, fmt, w_, h_)
    try:
        return r.render(scene, flags=flags)
    finally:
        pr.glRenderbufferStorageMultisample = orig


def render_coverage(
    V_T: np.ndarray,
    faces: np.ndarray,
    cam: Camera,
    supersample: int = 4,
    lighting: Lighting = Lighting(),
    face_levels=None,
) -> np.ndarray:
    """The target's radiance through ``cam`` (pinhole part): (h, w) float in [0, 1], its
    grey level times the share of each pixel it covers (see ``render_layers``)."""
    return render_layers(V_T, faces, cam, supersample, lighting, face_levels)[..., 0]


def render_layers(
    V_T: np.ndarray,
    faces: np.ndarray,
    cam: Camera,
    supersample: int = 4,
    lighting: Lighting = Lighting(),
    face_levels=None,
    with_depth: bool = False,
    two_sided: bool = False,
) -> np.ndarray:
    """Render a mesh placed in T through ``cam`` (pinhole part): (h, w, 2) float in
    [0, 1], the target's radiance and its coverage of each pixel; with ``with_depth``
    (h, w, 4), adding the sum of the sub-samples' z-depths (metres along the optical axis)
    over the samples and the share of samples with a depth (``depth_image`` makes the
    depth image of them).

    face_levels : (m,) optional albedo of each face in [0, 1] (a chessboard's squares).
    two_sided : draw both sides of every face (a mesh that is not closed: a plate seen
    from behind); else a face seen from behind is culled.
    Distortion, if the camera has any, is applied afterwards by ``distort``.
    """
    import pyrender
    import trimesh

    s = int(supersample)
    if s < 1 or s * max(cam.image_size) > 16384:
        raise ValueError(f"supersample must be >= 1 with size x supersample <= 16384, got {s}")
    w, h = cam.image_size
    depth = (np.asarray(V_T) - cam.t_T_cam) @ cam.R_T_from_cam[:, 2]
    znear = max(1e-3, 0.5 * depth.min()) if depth.max() > 0 else 1e-3
    zfar = max(10.0, 2.0 * depth.max())
    tm = trimesh.Trimesh(V_T, faces, process=False)
    # flat face colours (pyrender's FLAT mode): uniform white, or Lambert under the sun
    # with the dark side at the ambient level, shaded here per face
    shade = np.ones(len(faces))
    if lighting.mode == "sun":
        sun = np.asarray(lighting.sun_dir_T, float)
        sun = sun / np.linalg.norm(sun)
        lambert = np.clip(-tm.face_normals @ sun, 0.0, 1.0)
        shade = lighting.ambient + (1.0 - lighting.ambient) * lambert
    if face_levels is not None:
        shade = shade * np.clip(np.asarray(face_levels, float), 0.0, 1.0)
    colours = np.empty((len(faces), 4), np.uint8)
    colours[:, :3] = np.rint(255 * shade)[:, None]
    colours[:, 3] = 255
    tm.visual = trimesh.visual.ColorVisuals(tm, face_colors=colours)

    def scene():  # a mesh binds to one renderer's context: one scene per renderer
        sc = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
        sc.add(pyrender.Mesh.from_trimesh(tm, smooth=False))
        fx, fy, cx, cy = gl_intrinsics(cam.K, s)
        sc.add(
            pyrender.IntrinsicsCamera(fx, fy, cx, cy, znear=znear, zfar=zfar),
            pose=pose_gl_from_cv(cam.R_T_from_cam, cam.t_T_cam),
        )
        return sc

    flags = pyrender.RenderFlags.FLAT | (pyrender.RenderFlags.SKIP_CULL_FACES if two_sided else 0)
    col, _ = _render(w * s, h * s, scene(), flags | pyrender.RenderFlags.RGBA, colour_only=True)
    img = box_mean_u8(col[..., 0::3], s)  # R and A of RGBA: grey level and coverage
    if with_depth:  # linear z-depth, metres, 0 where no surface, at the pixels' centres
        _, z = _render(w * s, h * s, scene(), flags, multisample=False)
        zs = np.stack([z.astype(np.float32), (z > 0).astype(np.float32)], axis=2)
        img = np.concatenate([img, box_downsample(zs, s)], axis=2)
    img[..., 0] *= lighting.level
    img[..., :2] = np.clip(img[..., :2], 0.0, 1.0)
    return img


def distort(img_pinhole_fn, cam: Camera, supersample: int):
    """Apply the camera's lens distortion: render the pinhole image at ``supersample``
    times the resolution through ``img_pinhole_fn(cam_pinhole_hi)`` and resample it at the
    distorted pixel positions, then box-filter. Returns (h, w) or (h, w, c) float, as the
    pinhole image."""
    import cv2

    size_src, K_src, mx, my = _distortion_maps(cam.image_size, cam.K, cam.dist, supersample)
    src_cam = Camera(size_src, K_src, np.zeros(5), cam.R_T_from_cam, cam.t_T_cam)
    src = img_pinhole_fn(src_cam).astype(np.float32)
    hi = cv2.remap(src, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return box_downsample(hi, supersample)


#: the last lens's maps (``_distortion_maps``): a board's views or a stream of renders
#: through one camera compute them once
_MAPS: dict = {}


def _distortion_maps(size, K: np.ndarray, dist: np.ndarray, s: int):
    """Where each pixel of the distorted view at s times the resolution meets the pinhole
    image (rendered with the margin that the distorted border needs): that image's size
    (w, h) and K, and the maps mx, my (h s, w s) float32 of ``cv2.remap``. The distortion
    is undone on a coarse grid (the map is smooth) and interpolated up. The last lens's
    maps are kept."""
    import cv2

    key = (tuple(size), K.tobytes(), np.asarray(dist, float).tobytes(), s)
    kept = _MAPS.get(key)  # one lookup: another thread may replace the entry
    if kept is not None:
        return kept
    w, h = size
    K_hi = K.copy()
    K_hi[:2] *= s
    K_hi[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    K_hi[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    t = np.linspace(0.0, 1.0, 64)
    border = np.concatenate(
        [
            np.c_[t * (w - 1), 0 * t],
            np.c_[t * (w - 1), 0 * t + h - 1],
            np.c_[0 * t, t * (h - 1)],
            np.c_[0 * t + w - 1, t * (h - 1)],
        ]
    )
    und = cv2.undistortPoints(border.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    over = max(0.0, -und.min(), (und[:, 0] - (w - 1)).max(), (und[:, 1] - (h - 1)).max())
    pad = int(np.ceil((over + 2.0) * s))
    K_src = K_hi.copy()
    K_src[0, 2] += pad
    K_src[1, 2] += pad
    step = 8
    gu = np.arange(0, w * s + step, step, dtype=np.float64)
    gv = np.arange(0, h * s + step, step, dtype=np.float64)
    GU, GV = np.meshgrid(gu, gv)
    und = cv2.undistortPoints(
        np.c_[GU.ravel(), GV.ravel()].reshape(-1, 1, 2),
        K_hi,
        dist,
        P=K_src,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10),
    )
    und = und.reshape(len(gv), len(gu), 2).astype(np.float32)
    X, Y = np.meshgrid(np.arange(w * s, dtype=np.float32) / step, np.arange(h * s, dtype=np.float32) / step)
    mx = cv2.remap(np.ascontiguousarray(und[..., 0]), X, Y, interpolation=cv2.INTER_LINEAR)
    my = cv2.remap(np.ascontiguousarray(und[..., 1]), X, Y, interpolation=cv2.INTER_LINEAR)
    maps = ((w * s + 2 * pad, h * s + 2 * pad), K_src, mx, my)
    _MAPS.clear()
    _MAPS[key] = maps
    return maps


def box_downsample(img: np.ndarray, s: int) -> np.ndarray:
    """The mean of each s x s block: (h s, w s) or (h s, w s, c) float32 -> (h, w) or
    (h, w, c). OpenCV's area resampling, exact for an integer factor (to float32's
    rounding) and 40 times faster than numpy's mean over a reshaped array."""
    import cv2

    if s == 1:
        return img
    h, w = img.shape[0] // s, img.shape[1] // s
    out = cv2.resize(np.ascontiguousarray(img, np.float32), (w, h), interpolation=cv2.INTER_AREA)
    return out.reshape(h, w, *img.shape[2:])


def box_mean_u8(img_u8: np.ndarray, s: int) -> np.ndarray:
    """The mean of each s x s block of an 8-bit image, over 255: (h s, w s, c) uint8 ->
    (h, w, c) float32 in [0, 1]. The blocks are summed exactly in integers, then scaled
    once (3 times faster than ``box_downsample`` of the image made float first)."""
    if s == 1:
        return np.multiply(img_u8, np.float32(1.0 / 255), dtype=np.float32)
    h, w, c = img_u8.shape[0] // s, img_u8.shape[1] // s, img_u8.shape[2]
    acc = np.uint16 if s * s * 255 <= np.iinfo(np.uint16).max else np.uint32
    planes = np.ascontiguousarray(np.moveaxis(img_u8, -1, 0))  # (c, h s, w s): a copy only if interleaved
    rows = planes.reshape(c, h, s, w * s).sum(axis=2, dtype=acc)
    blocks = rows.reshape(c, h, w, s).sum(axis=3, dtype=acc)
    return np.ascontiguousarray(np.moveaxis(blocks * np.float32(1.0 / (s * s * 255)), 0, -1))


def render_image(
    V_T: np.ndarray,
    faces: np.ndarray,
    cam: Camera,
    supersample: int = 4,
    lighting: Lighting = Lighting(),
    sensor: Sensor = Sensor(),
    face_levels=None,
    depth: DepthSensor | None = None,
    two_sided: bool = False,
):
    """The camera's image of a mesh placed in T: (h, w) uint8 (8 bits) or uint16; both
    sides of its faces drawn with ``two_sided`` (``render_layers``).

    Lens distortion of ``cam`` is applied to the area-coverage image, then the sensor
    model (space level, blur, black level, noise, quantisation; ``render.sensor``).
    With ``depth``, returns (image, depth image): the registered z-depth (h, w) float32
    metres, NaN where no return (``render.sensor.depth_readout``), from the same render
    as the image (each sub-sample's own depth, so no multisampling offset).
    """
    layers = _camera_layers(V_T, faces, cam, supersample, lighting, face_levels, depth is not None, two_sided)
    img = expose_layers(layers, sensor)
    if depth is None:
        return img
    return img, depth_readout(layers[..., 2], layers[..., 3], depth)


def expose_layers(layers: np.ndarray, sensor: Sensor) -> np.ndarray:
    """The image a sensor records from rendered layers (h, w, >= 2): radiance and
    coverage (``render_layers``) through ``render.sensor.expose``."""
    return expose(layers[..., 0], layers[..., 1], sensor)


def target_layers(
    target,
    pose: Pose,
    cam: Camera,
    supersample: int = 4,
    lighting: Lighting = Lighting(),
    face_levels=None,
    with_depth: bool = False,
) -> np.ndarray:
    """What the sensor is exposed to, for a ``render.targets.Target`` at ``pose`` through
    ``cam`` (its lens distortion included): (h, w, 2) float32, the target's radiance and
    its coverage of each pixel (``render_layers``). ``expose_layers(layers, sensor)`` makes
    the image ``render_target`` gives with that sensor. With ``with_depth`` (h, w, 4): the
    depth layers added, which ``render.sensor.depth_readout(layers[..., 2], layers[..., 3],
    depth_sensor)`` makes the depth image of."""
    V_T = _placed(target, pose, cam)
    return _camera_layers(V_T, target.faces, cam, supersample, lighting, face_levels, with_depth, not target.closed)


def render_exposures(
    target, pose: Pose, cam: Camera, sensors, supersample: int = 4, lighting: Lighting = Lighting(), face_levels=None
) -> list:
    """One render of a ``render.targets.Target`` at ``pose`` through ``cam``, exposed
    through each of ``sensors`` (``render.sensor.Sensor``): a list of images as
    ``render_target`` gives them (noise draws or sensors of one scene for one render)."""
    layers = target_layers(target, pose, cam, supersample, lighting, face_levels)
    return [expose_layers(layers, s) for s in sensors]


def _camera_layers(
    V_T, faces, cam: Camera, supersample: int, lighting, face_levels, with_depth: bool, two_sided: bool = False
) -> np.ndarray:
    """``render_layers`` through the camera, its lens distortion included (``distort``)."""
    kw = dict(lighting=lighting, face_levels=face_levels, with_depth=with_depth, two_sided=two_sided)
    if cam.distorted:
        return distort(lambda c: render_layers(V_T, faces, c, 1, **kw), cam, supersample)
    return render_layers(V_T, faces, cam, supersample, **kw)


def check_ahead_of_camera(V_T: np.ndarray, cam: Camera) -> None:
    """ValueError unless every vertex (n, 3), frame T, lies ahead of the camera."""
    z_cam = (np.asarray(V_T, float) - cam.t_T_cam) @ cam.R_T_from_cam[:, 2]
    if np.any(z_cam <= 0):
        raise ValueError("the target lies (partly) behind the camera (z_cam <= 0): place the camera in front of it")


def render_target(target, pose: Pose, cam: Camera, **kw) -> np.ndarray:
    """Image of a ``render.targets.Target`` at ``pose`` (see render_image); both sides of
    the faces of a mesh that is not closed (``Target.closed``)."""
    return render_image(_placed(target, pose, cam), target.faces, cam, two_sided=not target.closed, **kw)


def _placed(target, pose: Pose, cam: Camera) -> np.ndarray:
    """The target's vertices in T (n, 3), checked ahead of the apex and of the camera."""
    V_T = pose.to_T(target.V_M)
    check_ahead_of_apex(V_T)
    check_ahead_of_camera(V_T, cam)
    return V_T
