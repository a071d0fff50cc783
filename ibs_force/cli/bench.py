"""``ibs-force bench``: timings, each set against a baseline measured in the same run."""

from __future__ import annotations

import time

import numpy as np

from ibs_force.tolerances import FORCE_REL_CONVERGED


def _median_time(fn, repeat: int) -> float:
    fn()  # warm up (imports, caches)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def resample_closed(xy: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced by arc length on the closed polygon xy (m, 2)."""
    seg = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    closed = np.vstack([xy, xy[:1]])
    return np.c_[np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])]


#: the bench's distorted lens: k1, k2, p1, p2, k3
LENS_DIST = (-0.2, 0.05, 4e-4, -3e-4, 0.0)

#: each ratio the bench reports: its key -> (the figure measured, the same run's baseline)
RATIOS = {
    "method3_exact_over_grid": ("method3_exact_us", "method3_grid_I20_us"),
    "method3_exact_over_grid_converged": ("method3_exact_us", "method3_grid_converged_us"),
    "estimate_over_naive": ("estimate_1024_ms", "naive_contour_1024_ms"),
    "offset_over_apex": ("estimate_offset_depth_ms", "estimate_1024_ms"),
    "range_over_apex": ("estimate_offset_range_ms", "estimate_1024_ms"),
    "stream_depth_over_apex": ("stream_depth_ms_per_frame", "stream_apex_ms_per_frame"),
    "stream_range_over_apex": ("stream_range_ms_per_frame", "stream_apex_ms_per_frame"),
    "stream_4096_roi_over_full": ("stream_4096_roi_ms_per_frame", "stream_4096_full_ms_per_frame"),
    "stream_2048_roi_over_full": ("stream_2048_roi_ms_per_frame", "stream_2048_full_ms_per_frame"),
    "startup_over_numpy": ("startup_s", "python_numpy_startup_s"),
    "silhouette_90k_over_all_faces": ("silhouette_90k_s", "silhouette_90k_all_faces_s"),
    "sweep_speedup": ("sweep_1_workers_s", "sweep_2_workers_s"),
}

#: the human table's rows of ``bench --sweep``: (key, what, unit, note)
SWEEP_ROWS = [
    ("sweep_1_workers_s", "a 200-task sweep (27 cases, 512 px), 1 Dask worker", "s", "baseline"),
    ("sweep_2_workers_s", "  the same on 2 workers", "s", ""),
    ("sweep_speedup", "  1 worker / 2 workers", "", "must be >= 1.7"),
    ("sweep_rows_identical", "  the same rows (1: yes)", "", "must be 1"),
]


def ratio(out: dict, key: str) -> float:
    """The ratio ``key`` of ``RATIOS`` from the figures in ``out``."""
    num, den = RATIOS[key]
    return out[num] / out[den]


#: the human table's rows: (key, what, unit, note); a figure --quick leaves out is skipped
ROWS = [
    ("method3_exact_us", "exact method 3, 1000-vertex contour", "us", ""),
    ("method3_grid_I20_us", "grid method 3, I = 20, same contour", "us", "baseline"),
    ("method3_exact_over_grid", "exact / grid", "", ""),
    ("method3_grid_converged_I", f"  the grid's I from which it errs below {FORCE_REL_CONVERGED:g} of |F|", "", ""),
    ("method3_grid_converged_us", "  grid method 3 at that I, same contour", "us", "baseline"),
    ("method3_exact_over_grid_converged", "  exact / grid at equal accuracy", "", "must be < 1"),
    ("method1_cylinder_s", "method 1, cylinder case 9 (mesh + integral)", "s", "must be <= 2 s"),
    ("method1_cylinder_rel_error", "  its error against exact method 3", "", f"converged: < {FORCE_REL_CONVERGED:g}"),
    ("estimate_1024_ms", "image to force, 1024 x 1024 8-bit, cylinder case 9", "ms", "must be <= 2 ms"),
    ("estimate_1024_segmentation_ms", "  segmentation (levels)", "ms", ""),
    ("estimate_1024_contour_ms", "  contour (mask, findContours, sub-pixel edges)", "ms", ""),
    ("estimate_1024_projection_ms", "  onto the f-plane, method 3 and the edge sensitivities (one pass)", "ms", ""),
    ("estimate_1024_integration_ms", "  the exact formula for segments near the beam's axis", "ms", ""),
    (
        "estimate_1024_real_ms",
        "  the same frame through a real camera (PSF 0.6 px, 0.5 % noise)",
        "ms",
        "must be <= 2 ms",
    ),
    ("estimate_1024_lens_ms", "  and through a distorted lens (k1 -0.2, tangential 4e-4)", "ms", ""),
    ("estimate_page_faults_per_frame", "  page faults per frame (glibc keeps the buffers)", "", ""),
    ("estimate_offset_depth_ms", "a camera 0.5 m beside the apex with its depth image (sphere case 11)", "ms", ""),
    ("estimate_offset_range_ms", "  the same with one range", "ms", ""),
    ("offset_over_apex", "  depth image / image at the apex", "", "goal <= 3"),
    ("range_over_apex", "  one range / image at the apex", "", "goal <= 1.5"),
    ("naive_contour_1024_ms", "threshold + cv2.findContours alone, same frame", "ms", "baseline"),
    (
        "stream_ms_per_frame",
        "a stream of real-camera frames in one process, per frame beyond decoding",
        "ms",
        "goal <= 3 ms",
    ),
    ("stream_apex_ms_per_frame", "estimate_stream at the apex (cylinder case 9, real camera), mean", "ms", "baseline"),
    ("stream_apex_p50_ms", "  its latency: median", "ms", ""),
    ("stream_apex_p99_ms", "  99th percentile", "ms", ""),
    ("stream_apex_worst_ms", "  worst frame", "ms", ""),
    ("stream_depth_ms_per_frame", "estimate_stream of (image, depth) frames, the offset camera, mean", "ms", ""),
    ("stream_depth_p50_ms", "  its latency: median", "ms", ""),
    ("stream_depth_p99_ms", "  99th percentile", "ms", ""),
    ("stream_depth_worst_ms", "  worst frame", "ms", ""),
    ("stream_depth_over_apex", "  depth stream / apex stream", "", "goal <= 3"),
    ("stream_range_ms_per_frame", "estimate_stream of images with one range, the offset camera, mean", "ms", ""),
    ("stream_range_p50_ms", "  its latency: median", "ms", ""),
    ("stream_range_p99_ms", "  99th percentile", "ms", ""),
    ("stream_range_worst_ms", "  worst frame", "ms", ""),
    ("stream_range_over_apex", "  range stream / apex stream", "", "goal <= 1.5"),
    ("frame_alloc_bytes", "  a depth frame's peak Python/numpy allocation after the first frames", "B", "goal: 0"),
    ("frame_alloc_kept_bytes", "  still held once its estimate is dropped", "B", "goal: 0"),
    ("frame_alloc_apex_bytes", "  the same for an apex frame", "B", ""),
    ("stream_one_core_apex_ms_per_frame", "the apex stream in a process bound to one core", "ms", ""),
    ("stream_one_core_depth_ms_per_frame", "  the depth stream, same process", "ms", ""),
    (
        "stream_4096_full_ms_per_frame",
        "a 4096 px stream, the target 5 % of the view, every frame whole",
        "ms",
        "baseline",
    ),
    (
        "stream_4096_roi_ms_per_frame",
        "  the same with its region of interest tracked (roi=True), mean",
        "ms",
        "goal <= 4 ms",
    ),
    ("stream_4096_roi_p50_ms", "  its latency: median", "ms", ""),
    ("stream_4096_roi_worst_ms", "  worst frame (a full frame)", "ms", ""),
    ("stream_4096_roi_over_full", "  region of interest / whole frames", "", ""),
    ("stream_4096_roi_cropped_share", "  share of its frames estimated on a crop", "", ""),
    ("stream_4096_roi_dF_over_err", "  largest force change against the whole frame's, over its stated error", "", ""),
    ("stream_2048_full_ms_per_frame", "a 2048 px stream, the same view, every frame whole", "ms", "baseline"),
    ("stream_2048_roi_ms_per_frame", "  with its region of interest tracked, mean", "ms", ""),
    ("stream_2048_roi_over_full", "  region of interest / whole frames", "", ""),
    (
        "track_ms_per_frame",
        "ibs_force.track of 1024 px frames with depth (camera 0.5 m beside the apex), per frame beyond the estimates",
        "ms",
        "goal <= 10 ms",
    ),
    ("startup_s", "one-image estimate, a new process, wall", "s", "goal <= 0.8 s"),
    ("python_numpy_startup_s", "  baseline: python -c 'import numpy'", "s", "baseline"),
    ("startup_over_numpy", "  estimate / baseline", "", ""),
    ("estimate_over_naive", "estimate / baseline", "", ""),
    (
        "silhouette_90k_s",
        "truth's silhouette of a 90 k-face torus (faces at fold edges; 7 k with --quick)",
        "s",
        "",
    ),
    ("silhouette_90k_all_faces_s", "  baseline: the union of every projected face", "s", "baseline"),
    ("silhouette_90k_over_all_faces", "  silhouette / baseline", "", "must be < 1"),
    ("silhouette_1M_s", "truth's silhouette of a 1 M-face torus", "s", "goal <= 20 s"),
    ("silhouette_1M_peak_GB", "  peak memory of its process (after the 90 k runs)", "GB", "goal <= 4 GB"),
    ("truth_1M_s", "truth (methods 1 and 3) on the 1 M-face torus", "s", "goal <= 20 s"),
    ("truth_1M_peak_GB", "  peak memory of the process so far", "GB", "goal <= 4 GB"),
]


#: the grid's ring counts tried for its converged time: I = 20 doubled
GRID_RINGS = (20, 40, 80, 160, 320, 640)


def grid_converged_rings(th, contour_xy_f: np.ndarray) -> int:
    """The smallest I of GRID_RINGS from which grid method 3's error on the contour (n, 2),
    f-plane metres, stays below FORCE_REL_CONVERGED of |F| against exact method 3 (the
    grid's error is not monotone in I); the largest I if none."""
    from ibs_force.estimator.method3 import force_exact, force_grid

    F_exact = force_exact(th, [contour_xy_f])
    errs = [np.max(np.abs(force_grid(th, [contour_xy_f], i) - F_exact)) / np.linalg.norm(F_exact) for i in GRID_RINGS]
    ok = np.array(errs) < FORCE_REL_CONVERGED
    bad = np.nonzero(~ok)[0]
    first = int(bad[-1]) + 1 if len(bad) else 0
    return GRID_RINGS[min(first, len(GRID_RINGS) - 1)]


def run_bench(repeat: int = 200, quick: bool = False) -> dict:
    from ibs_force.cli.bench_track import bench_track
    from ibs_force.estimator.method3 import force_exact, force_grid
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.targets import method1, study_target
    from ibs_force.study import get_case, rel_error, study_silhouette_f

    if quick:
        repeat = max(5, repeat // 20)
    th = Thruster()
    case = get_case("cylinder", 9)
    contour = resample_closed(study_silhouette_f(case, th.f), 1000)
    out: dict = {}
    out["method3_exact_us"] = 1e6 * _median_time(lambda: force_exact(th, [contour]), repeat)
    out["method3_grid_I20_us"] = 1e6 * _median_time(lambda: force_grid(th, [contour], 20), repeat)
    out["method3_exact_over_grid"] = ratio(out, "method3_exact_over_grid")
    rings = grid_converged_rings(th, contour)
    out["method3_grid_converged_I"] = rings
    out["method3_grid_converged_us"] = 1e6 * _median_time(
        lambda: force_grid(th, [contour], rings), max(3, repeat // 20)
    )
    out["method3_exact_over_grid_converged"] = ratio(out, "method3_exact_over_grid_converged")

    def m1():
        return method1(th, study_target("cylinder"), case.pose)

    out["method1_cylinder_s"] = _median_time(m1, 1 if quick else 3)
    ref = force_exact(th, [study_silhouette_f(case, th.f)])
    out["method1_cylinder_rel_error"] = rel_error(m1().force_N, ref, th)
    out.update(bench_estimate(th, repeat))
    out.update(bench_track(quick))
    out.update(bench_silhouette(th, quick))
    out["_rows"] = list(ROWS)
    return out


def bench_silhouette(th, quick: bool = False) -> dict:
    """truth's silhouette builder on fine tori (non-convex, a real hole) against the union
    of every projected face, and its time and memory at 1 M faces (skipped by --quick)."""
    import resource

    import shapely
    import trimesh

    from ibs_force.estimator.frames import project_from_apex
    from ibs_force.render.targets import projected_union
    from ibs_force.study import Pose

    pose = Pose((0.0, 0.5, 8.0), (40.0, 20.0, 0.0))

    def projected(n):
        tm = trimesh.creation.torus(1.0, 0.3, major_sections=n, minor_sections=n // 2)
        return project_from_apex(pose.to_T(np.asarray(tm.vertices)), th.f), np.asarray(tm.faces)

    out = {}
    xy, F = projected(120 if quick else 300)  # 7 k faces with --quick, else 90 k
    out["silhouette_90k_s"] = _median_time(lambda: projected_union(xy, F), 1 if quick else 3)
    out["silhouette_90k_all_faces_s"] = _median_time(lambda: shapely.unary_union(shapely.polygons(xy[F])), 1)
    out["silhouette_90k_over_all_faces"] = ratio(out, "silhouette_90k_over_all_faces")
    if not quick:
        xy, F = projected(1000)
        out["silhouette_1M_s"] = _median_time(lambda: projected_union(xy, F), 1)
        out["silhouette_1M_peak_GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        from ibs_force.cli.truth import truth
        from ibs_force.render.targets import Target

        tm = trimesh.creation.torus(1.0, 0.3, major_sections=1000, minor_sections=500)
        torus = Target("torus", np.asarray(tm.vertices), np.asarray(tm.faces), convex=False)
        out["truth_1M_s"] = _median_time(lambda: truth(th, torus, pose), 1)  # methods 1 and 3
        out["truth_1M_peak_GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return out


def bench_estimate(th, repeat: int) -> dict:
    """Image array to force on a rendered 1024 x 1024 frame; stage medians; the bare
    OpenCV contour on the same frame as the baseline."""
    import cv2

    from ibs_force.estimator.estimate import estimate
    from ibs_force.render.images import render_exposures, render_target
    from ibs_force.render.sensor import Sensor
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case, validation_camera

    cam = validation_camera(1024)
    case = get_case("cylinder", 9)
    n_stream = 8 if repeat >= 100 else 2  # the stream's noise draws
    # one render: sharp, through a real camera, and the stream's frames
    img, real, *frames = render_exposures(
        study_target("cylinder"),
        case.pose,
        cam,
        [Sensor(), Sensor.real_camera(), *(Sensor.real_camera(seed=k) for k in range(n_stream))],
    )
    import resource

    estimate(img, cam, thruster=th)  # compile / load the kernels
    stages: dict = {}
    totals = []
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeat):
        t0 = time.perf_counter()
        est = estimate(img, cam, thruster=th)
        totals.append(time.perf_counter() - t0)
        for k, v in est.timings_ms.items():
            stages.setdefault(k, []).append(v)
    out = {
        "estimate_1024_ms": 1e3 * float(np.median(totals)),
        "estimate_page_faults_per_frame": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / repeat,
    }
    for k, v in stages.items():
        out[f"estimate_1024_{k}_ms"] = float(np.median(v))
    thr = est.sil.levels.threshold

    def naive():
        _, m = cv2.threshold(img, thr, 1, cv2.THRESH_BINARY)
        cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)

    out["naive_contour_1024_ms"] = 1e3 * _median_time(naive, repeat)
    out["estimate_over_naive"] = ratio(out, "estimate_over_naive")
    out["estimate_1024_real_ms"] = 1e3 * _median_time(lambda: estimate(real, cam, thruster=th), repeat)
    from dataclasses import replace

    lens = replace(cam, dist=np.array(LENS_DIST))
    seen = render_target(study_target("cylinder"), case.pose, lens, sensor=Sensor.real_camera())
    out["estimate_1024_lens_ms"] = 1e3 * _median_time(lambda: estimate(seen, lens, thruster=th), repeat)
    out.update(bench_offset(th, max(5, repeat // 10)))
    out["offset_over_apex"] = ratio(out, "offset_over_apex")
    out["range_over_apex"] = ratio(out, "range_over_apex")
    out.update(bench_rate(th, cam, frames, 100 if repeat < 100 else 1000))
    out.update(bench_roi(th, quick=repeat < 100))
    out.update(bench_stream(th, cam, frames, 100 if repeat < 100 else 1000, quick=repeat < 100))
    return out


def offset_frame(th, noise_m: float = 0.0):
    """The bench's camera 0.5 m beside the apex (sphere case 11, 1024 px) and its image
    and depth image (``DepthSensor`` with noise_m, metres): (cam, image, depth_m)."""
    from ibs_force.render.images import render_target
    from ibs_force.render.sensor import DepthSensor
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case, offset_camera

    case = get_case("sphere", 11)
    cam = offset_camera(1024, th.alpha0_deg, (0.5, 0.0, 0.0), case.pose.com_T)
    img, depth_m = render_target(study_target("sphere"), case.pose, cam, depth=DepthSensor(noise_m=noise_m))
    return cam, img, depth_m


def bench_offset(th, repeat: int) -> dict:
    """A camera 0.5 m beside the apex (sphere case 11, 1024 px) with its depth image, and
    with one range: image to force, ms."""
    from ibs_force.estimator.estimate import estimate

    cam, img, depth_m = offset_frame(th)
    return {
        "estimate_offset_depth_ms": 1e3 * _median_time(lambda: estimate(img, cam, thruster=th, depth=depth_m), repeat),
        "estimate_offset_range_ms": 1e3
        * _median_time(lambda: estimate(img, cam, thruster=th, range_m=OFFSET_RANGE_M), repeat),
    }


#: the bench's range for the offset camera, metres along its axis (the sphere's distance)
OFFSET_RANGE_M = 5.0


def stream_latencies(frames: list, cam, th, n_frames: int, range_m=None, roi: bool = False, seen=None) -> np.ndarray:
    """``estimate_stream`` over ``n_frames`` frames (``frames`` repeated; ``roi``: its
    region of interest tracked): each frame's latency, ms (n_frames,), the first frame's
    included; ``seen(k, estimate)`` called on each, if given, off the clock. An error
    record is an error here."""
    from ibs_force.estimator.stream import FrameError, estimate_stream

    feed = (frames[k % len(frames)] for k in range(n_frames))
    it = estimate_stream(feed, cam, thruster=th, range_m=range_m, roi=roi)
    ts = np.empty(n_frames)
    for k in range(n_frames):
        t0 = time.perf_counter()
        est = next(it)
        ts[k] = 1e3 * (time.perf_counter() - t0)
        if isinstance(est, FrameError):
            raise RuntimeError(f"bench frame {k}: {est.error}")
        if seen is not None:
            seen(k, est)
    return ts


def _latency_keys(name: str, ts: np.ndarray) -> dict:
    return {
        f"stream_{name}_ms_per_frame": float(np.mean(ts)),
        f"stream_{name}_p50_ms": float(np.percentile(ts, 50)),
        f"stream_{name}_p99_ms": float(np.percentile(ts, 99)),
        f"stream_{name}_worst_ms": float(np.max(ts)),
    }


def frame_allocation(frames: list, cam, th, warm: int = 3) -> tuple[int, int]:
    """tracemalloc over one frame of an ``estimate_stream`` after ``warm`` frames: the
    frame's peak allocation beyond what was held before it, and what is still held once
    its estimate is dropped, bytes (Python and numpy allocations, the compiled kernels'
    arrays among them)."""
    import tracemalloc

    from ibs_force.estimator.stream import estimate_stream

    it = estimate_stream((frames[k % len(frames)] for k in range(warm + 1)), cam, thruster=th)
    for _ in range(warm):
        next(it)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        est = next(it)
        peak = tracemalloc.get_traced_memory()[1]
        del est
        now = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    return peak - base, now - base


def bench_rate(th, cam, frames: list, n_frames: int) -> dict:
    """Streams at frame rate (``estimator.stream.estimate_stream``): the apex path on
    ``frames`` (real-camera 1024 px frames of ``cam``), the depth path and the range path
    on the offset camera's frame (``offset_frame``): latency per frame, its median, 99th
    percentile and worst, ms; a depth frame's allocation; and the apex and depth streams
    again in a process bound to one core (``os.sched_setaffinity``), where there is one."""
    cam_o, img_o, depth_o = offset_frame(th)
    out = _latency_keys("apex", stream_latencies(frames, cam, th, n_frames))
    out.update(_latency_keys("depth", stream_latencies([(img_o, depth_o)], cam_o, th, n_frames)))
    out.update(_latency_keys("range", stream_latencies([img_o], cam_o, th, n_frames, OFFSET_RANGE_M)))
    out["stream_depth_over_apex"] = ratio(out, "stream_depth_over_apex")
    out["stream_range_over_apex"] = ratio(out, "stream_range_over_apex")
    out["frame_alloc_bytes"], out["frame_alloc_kept_bytes"] = frame_allocation([(img_o, depth_o)], cam_o, th)
    out["frame_alloc_apex_bytes"] = frame_allocation(frames, cam, th)[0]
    out.update(one_core_streams(max(10, n_frames // 10)))
    return out


#: the big-sensor streams: cylinder case 9 through a camera of this focal length (px) at
#: 4096 px covers about 5 % of the view (so it does at 2048 px, the focal length halved);
#: frame k of ROI_DRAWS noise draws places it k ROI_DRIFT_PX further (then starts over)
ROI_FX_4096 = 2432.0
ROI_DRIFT_PX = (2, 1)
ROI_DRAWS = 4


def view_window(target, pose, cam, pad_px: int = 24):
    """The window of ``cam``'s view that holds the target at ``pose``: its vertices' box
    with pad_px around, its corner and size even (a window of a 2x smaller view is whole
    pixels), as an ``estimator.roi.Crop``, and its camera (``roi.crop_camera``): a big
    frame's target is rendered at the window's size, then placed into the frame."""
    from ibs_force.estimator import roi
    from ibs_force.estimator.camera import T_to_pixels

    uv = T_to_pixels(cam, pose.to_T(target.V_M))
    x0, y0 = (np.floor(uv.min(axis=0) - pad_px).astype(int) // 2) * 2
    x1, y1 = -(-np.ceil(uv.max(axis=0) + pad_px).astype(int) // 2) * 2
    win = roi.Crop(int(x0), int(y0), int(x1 - x0), int(y1 - y0))
    return win, roi.crop_camera(cam, win)


def roi_camera(size: int):
    """The big-sensor streams' camera at the apex: ``size`` px square, ``ROI_FX_4096``
    scaled to it."""
    from ibs_force.estimator.camera import Camera

    c, fx = (size - 1) / 2, ROI_FX_4096 * size / 4096
    return Camera((size, size), np.array([[fx, 0.0, c], [0.0, fx, c], [0.0, 0.0, 1.0]]))


def roi_scene() -> tuple:
    """The big-sensor streams' target rendered once, through the window of the 4096 px
    view that holds it (``view_window``): (the window, its layers (h, w, 2)); a 4096 px
    render would cost 16 times the window's pixels."""
    from ibs_force.render.images import target_layers
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case

    pose = get_case("cylinder", 9).pose
    win, win_cam = view_window(study_target("cylinder"), pose, roi_camera(4096))
    return win, target_layers(study_target("cylinder"), pose, win_cam, supersample=2)


def roi_frames(size: int, n_draws: int, scene: tuple) -> list:
    """``n_draws`` frames of ``roi_camera(size)`` (4096 or 2048 px), real camera (PSF
    0.6 px, 0.5 % noise): the window's layers of ``roi_scene`` (2x2-averaged for 2048:
    the same coverage at half the resolution) placed drifting into frames exposed whole
    through the sensor."""
    from ibs_force.render.images import box_downsample, expose_layers
    from ibs_force.render.sensor import Sensor

    win, layers = scene
    s = 4096 // size
    layers, x0, y0 = box_downsample(layers, s), win.x0 // s, win.y0 // s
    h, w = layers.shape[:2]
    frames = []
    for k in range(n_draws):
        full = np.zeros((size, size, 2), np.float32)
        u, v = x0 + k * ROI_DRIFT_PX[0], y0 + k * ROI_DRIFT_PX[1]
        full[v : v + h, u : u + w] = layers
        frames.append(expose_layers(full, Sensor.real_camera(seed=k)))
    return frames


def bench_roi(th, quick: bool = False) -> dict:
    """Big sensors in a stream (``estimate_stream(roi=True)``): 4096 and 2048 px frames, the
    target about 5 % of the view (``roi_frames``), every frame whole against the region of
    interest tracked, in the same run (``roi_stream_figures``)."""
    out = {}
    n_full, n_roi = (ROI_DRAWS, 60) if quick else (30, 300)
    scene = roi_scene()
    for size in (4096, 2048):
        out.update(roi_stream_figures(th, roi_camera(size), roi_frames(size, ROI_DRAWS, scene), n_full, n_roi))
    return out


def roi_stream_figures(th, cam, frames: list, n_full: int, n_roi: int) -> dict:
    """``frames`` of ``cam`` (``roi_frames``) streamed whole (``n_full`` frames) and with
    the region of interest tracked (``n_roi``): latency per frame (the first frame's and
    the periodic full frames' included), the share of frames cropped, and the largest force
    change against the whole frame's estimate of the same image over its stated error."""
    size = cam.width
    whole, crops, moved = {}, [], []

    def full_seen(k, est):
        whole.setdefault(k % len(frames), (est.force_N, est.force_err_N))

    def roi_seen(k, est):
        F, err = whole[k % len(frames)]
        crops.append(est.sil.mask.shape != (size, size))
        moved.append(float(np.max(np.abs(est.force_N - F))) / err)

    out = _latency_keys(f"{size}_full", stream_latencies(frames, cam, th, n_full, seen=full_seen))
    out.update(_latency_keys(f"{size}_roi", stream_latencies(frames, cam, th, n_roi, roi=True, seen=roi_seen)))
    out[f"stream_{size}_roi_over_full"] = ratio(out, f"stream_{size}_roi_over_full")
    out[f"stream_{size}_roi_cropped_share"] = float(np.mean(crops))
    out[f"stream_{size}_roi_dF_over_err"] = max(moved)
    return out


#: the one-core run's script: both streams, their mean ms per frame as JSON on stdout
ONE_CORE_SCRIPT = """
import json, os, sys
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
from ibs_force.cli import bench
print(json.dumps(bench.one_core_figures(int(sys.argv[1]))))
"""


def one_core_figures(n_frames: int) -> dict:
    """The apex and depth streams' mean ms per frame in this process (``one_core_streams``)."""
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.images import render_exposures
    from ibs_force.render.sensor import Sensor
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case, validation_camera

    th = Thruster()
    cam = validation_camera(1024)
    (img,) = render_exposures(study_target("cylinder"), get_case("cylinder", 9).pose, cam, [Sensor.real_camera()])
    cam_o, img_o, depth_o = offset_frame(th)
    apex = stream_latencies([img], cam, th, n_frames)[1:]
    depth = stream_latencies([(img_o, depth_o)], cam_o, th, n_frames)[1:]
    return {
        "stream_one_core_apex_ms_per_frame": float(np.mean(apex)),
        "stream_one_core_depth_ms_per_frame": float(np.mean(depth)),
    }


def one_core_streams(n_frames: int) -> dict:
    """``one_core_figures`` in a new process bound to one core (``taskset -c 0``'s
    binding, by ``os.sched_setaffinity``); nothing where the system cannot bind one."""
    import json
    import os
    import shutil
    import subprocess
    import sys

    if not hasattr(os, "sched_setaffinity") or shutil.which("taskset") is None:
        return {}
    run = subprocess.run(
        [sys.executable, "-c", ONE_CORE_SCRIPT, str(n_frames)], check=True, capture_output=True, text=True
    )
    return json.loads(run.stdout.strip().splitlines()[-1])


def bench_stream(th, cam, frames: list, n_frames: int, quick: bool = False) -> dict:
    """A stream of ``n_frames`` real-camera frames (``frames`` repeated: noise realisations) through
    the stream loop of ``estimate`` in one process, records written to memory: ms per frame
    beyond decoding. And the start-up of a one-image ``estimate`` process, against a bare
    ``python -c 'import numpy'`` of the same interpreter."""
    import io
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from ibs_force.cli import stream
    from ibs_force.estimator.camera import save_camera
    from ibs_force.outputs import write_png

    feed = ((k, "memory", None, frames[k % len(frames)]) for k in range(n_frames))
    t0 = time.perf_counter()
    done, _ = stream.run_stream(feed, cam, th, None, True, None, stream.Writer(io.StringIO(), "jsonl"))
    out = {"stream_frames": done, "stream_ms_per_frame": 1e3 * (time.perf_counter() - t0) / n_frames}
    with tempfile.TemporaryDirectory() as d:
        img, cam_file = Path(d) / "f.png", Path(d) / "c.json"
        write_png(img, frames[0])
        save_camera(cam, cam_file)

        def wall(argv):
            ts = []
            for _ in range(1 if quick else 3):
                t0 = time.perf_counter()
                subprocess.run(argv, check=True, capture_output=True)
                ts.append(time.perf_counter() - t0)
            return float(np.median(ts))

        out["startup_s"] = wall(
            [sys.executable, "-m", "ibs_force.cli", "estimate", str(img), "--camera", str(cam_file), "--json"]
        )
        out["python_numpy_startup_s"] = wall([sys.executable, "-c", "import numpy"])
    out["startup_over_numpy"] = ratio(out, "startup_over_numpy")
    return out


#: the sweep benchmark: 200 tasks (the 27 study cases, noise and calibration drawn), 512 px
SWEEP_BENCH = """
seed = 11
[grid]
case = ["all"]
size = [512]
psf = [0.6]
[monte_carlo]
draws = 8
noise = {mean = 0.005, sigma = 0.002}
calib_c_px = {mean = 0.0, sigma = 0.2}
"""


def bench_sweep(n_tasks: int = 200) -> dict:
    """The same ``n_tasks``-task sweep on a local cluster of 1 worker, then of 2 (one
    thread each, ``sweep.local_cluster``; each started before its clock runs): seconds,
    the speed-up, and whether the rows agree."""
    import tempfile
    from pathlib import Path

    from ibs_force import sweep
    from ibs_force.outputs import atomic_write

    with tempfile.TemporaryDirectory() as d:
        spec_file = Path(d) / "bench.toml"
        atomic_write(spec_file, SWEEP_BENCH.encode())
        tasks = sweep.expand_tasks(sweep.load_sweep(spec_file))[:n_tasks]
        out, rows = {"sweep_tasks": len(tasks)}, {}
        for n in (1, 2):
            with sweep.local_cluster(n) as cluster:
                parts = Path(d) / f"w{n}"
                info = sweep.run_sweep(tasks, parts, scheduler=cluster.scheduler_address)
                out[f"sweep_{n}_workers_s"] = info["seconds"]
                rows[n] = sweep.collect(parts, tasks).to_pylist()
        keep = lambda r: {k: v for k, v in r.items() if not k.endswith("_s") and k != "estimate_ms"}  # noqa: E731
        out["sweep_speedup"] = ratio(out, "sweep_speedup")
        out["sweep_rows_identical"] = float(
            all(keep(a) == keep(b) for a, b in zip(rows[1], rows[2])) and len(rows[1]) == len(rows[2]) == len(tasks)
        )
    return out
