"""``ibs-force validate``: the study's 27 cases rendered, estimated and compared with mesh truth."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ibs_force.estimator.camera import Camera
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.thruster import Thruster
from ibs_force.study import CASES, rel_error, validation_camera


@lru_cache(maxsize=64)
def _truth(th: Thruster, target: str, case: int) -> np.ndarray:
    """Method 1's force for a study case (cached: validate --plot renders each case 9 times)."""
    from ibs_force.render.targets import method1, study_target
    from ibs_force.study import get_case

    return method1(th, study_target(target), get_case(target, case).pose).force_N


def naive_force(img: np.ndarray, cam: Camera, th: Thruster) -> np.ndarray:
    """The naive pipeline, for scale: Otsu's threshold, ``cv2.findContours``' pixel-centre
    polygons as they come, exact method 3. Force (3,), N, frame T."""
    import cv2

    from ibs_force.estimator.camera import pixels_to_f_plane
    from ibs_force.estimator.method3 import force_exact, orient

    img8 = img if img.dtype == np.uint8 else cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    _, m = cv2.threshold(img8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    cs, hier = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return np.zeros(3)
    polys = [
        orient(pixels_to_f_plane(cam, c.reshape(-1, 2).astype(float), th.f), hole=h[3] >= 0)
        for c, h in zip(cs, hier[0])
        if len(c) >= 3
    ]
    return force_exact(th, polys)


def validate(
    th: Thruster,
    sizes=(1024,),
    supersample: int = 4,
    lighting=None,
    sensor=None,
    progress=None,
    camera_for_size=validation_camera,
    psf_sigma_px=None,
    camera_offset=None,
    depth=None,
    modes=("depth",),
) -> list[dict]:
    """For each case and image size: image force, method 1, their relative error, the
    stated 1-sigma error, the warnings and the quality flags (``psf_sigma_px``: a tag for
    the rows).

    camera_offset : (3,) metres in T: the camera there (``offset_camera``), its depth
    image through ``depth`` (a ``DepthSensor``), estimated in each of ``modes``: "depth"
    (the depth image) and "range" (the CoM's distance along the optical axis)."""
    from ibs_force.render.images import Lighting, render_target
    from ibs_force.render.sensor import DepthSensor, Sensor
    from ibs_force.render.targets import study_target
    from ibs_force.study import offset_camera

    lighting = lighting or Lighting()
    sensor = sensor or Sensor()
    rows = []
    for size in sizes:
        for c in CASES:
            ref = _truth(th, c.target, c.case)
            if camera_offset is None:
                cam: Camera = camera_for_size(size)
                img = render_target(
                    study_target(c.target), c.pose, cam, supersample=supersample, lighting=lighting, sensor=sensor
                )
                runs = [("apex", estimate(img, cam, thruster=th))]
            else:
                cam = offset_camera(size, th.alpha0_deg, camera_offset, c.pose.com_T)
                img, depth_m = render_target(
                    study_target(c.target),
                    c.pose,
                    cam,
                    supersample=supersample,
                    lighting=lighting,
                    sensor=sensor,
                    depth=depth or DepthSensor(),
                )
                range_m = float(((np.asarray(c.pose.com_T) - cam.t_T_cam) @ cam.R_T_from_cam)[2])
                runs = [
                    (
                        m,
                        estimate(img, cam, thruster=th, depth=depth_m)
                        if m == "depth"
                        else estimate(img, cam, thruster=th, range_m=range_m),
                    )
                    for m in modes
                ]
            for mode, est in runs:
                rows.append(
                    {
                        "target": c.target,
                        "case": c.case,
                        "size_px": int(size),
                        "psf_sigma_px": sensor.psf_sigma_px if psf_sigma_px is None else psf_sigma_px,
                        "camera_offset_m": [0.0, 0.0, 0.0]
                        if camera_offset is None
                        else list(map(float, camera_offset)),
                        "mode": mode,
                        "force_N": {"image": est.force_N.tolist(), "method1": ref.tolist()},
                        "rel_error": rel_error(est.force_N, ref, th),
                        "naive_rel_error": rel_error(naive_force(img, cam, th), ref, th) if mode == "apex" else None,
                        "force_err_N": est.force_err_N,
                        "warnings": est.warnings,
                        "flags": list(est.quality.flags),
                    }
                )
            if progress:
                progress()
    return rows


#: lateral offsets, metres along x_T, of ``validate --camera-offset ... --plot``
PLOT_OFFSETS_M = (0.0, 0.25, 0.5, 1.0, 1.5)


def offsets_png(rows: list[dict], limit_depth: float) -> bytes:
    """Error against the camera's lateral offset (rows with an offset along x_T only),
    depth and range modes, one line per case: a PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    floor = 1e-9
    rows = [r for r in rows if r["camera_offset_m"][1] == 0 and r["camera_offset_m"][2] == 0]  # lateral only
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), dpi=120, sharey=True)
    for ax, mode in zip(axes, ("depth", "range")):
        for target, marker, colour in (("cylinder", "o", "C0"), ("sphere", "s", "C1")):
            for case in sorted({r["case"] for r in rows if r["target"] == target}):
                rr = sorted(
                    (r for r in rows if r["target"] == target and r["case"] == case and r["mode"] == mode),
                    key=lambda r: r["camera_offset_m"][0],
                )
                ax.plot(
                    [r["camera_offset_m"][0] for r in rr],
                    [max(r["rel_error"], floor) for r in rr],
                    marker=marker,
                    lw=0.8,
                    ms=3,
                    alpha=0.7,
                    color=colour,
                )
            ax.plot([], [], marker + "-", color=colour, label=f"{target} cases")
        if mode == "depth":
            ax.axhline(limit_depth, ls="--", color="k", lw=1, label=f"goal {limit_depth:g}")
        ax.set_yscale("log")
        ax.set_xlabel("camera's lateral offset from the apex, m (x_T)")
        ax.set_title("depth image" if mode == "depth" else "one range (the CoM's, along the axis)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("|F_image - F_method1|_max / |F|")
    fig.suptitle(f"A camera away from the apex, the study's 27 cases (errors below {floor:g} drawn at it)")
    return figure_png(fig)


def errors_png(rows: list[dict], psf_rows: list[dict], limit: float, limit_psf15: float) -> bytes:
    """Two panels, one line per case: error against image size, and (if ``psf_rows``)
    against the PSF's sigma at one size, the goals as dashed lines: a PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    floor = 1e-9
    fig, axes = plt.subplots(1, 2 if psf_rows else 1, figsize=(12 if psf_rows else 7, 4.5), dpi=120, squeeze=False)

    def lines(ax, rr_all, key):
        for target, marker in (("cylinder", "o"), ("sphere", "s")):
            for case in sorted({r["case"] for r in rr_all if r["target"] == target}):
                rr = sorted((r for r in rr_all if r["target"] == target and r["case"] == case), key=lambda r: r[key])
                ax.plot(
                    [r[key] for r in rr],
                    [max(r["rel_error"], floor) for r in rr],
                    marker=marker,
                    lw=0.8,
                    ms=3,
                    alpha=0.7,
                    color="C0" if target == "cylinder" else "C1",
                )
        ax.plot([], [], "o-", color="C0", label="cylinder cases")
        ax.plot([], [], "s-", color="C1", label="sphere cases")
        ax.set_yscale("log")
        ax.set_ylabel("|F_image - F_method1|_max / |F|")
        ax.grid(True, which="both", alpha=0.3)

    ax = axes[0, 0]
    lines(ax, rows, "size_px")
    ax.axhline(limit, ls="--", color="k", lw=1, label=f"goal {limit:g} at 1024 px")
    ax.set_xscale("log", base=2)
    sizes = sorted({r["size_px"] for r in rows})
    ax.set_xticks(sizes, [str(v) for v in sizes])
    ax.set_xlabel("image size (px)")
    ax.set_title(f"against image size (errors below {floor:g} drawn at it)", fontsize=10)
    ax.legend(fontsize=8)
    if psf_rows:
        ax = axes[0, 1]
        lines(ax, psf_rows, "psf_sigma_px")
        ax.plot([0, 1], [limit, limit], "k--", lw=1, label=f"goal {limit:g} (sigma <= 1 px)")
        ax.plot([1.5], [limit_psf15], "kv", label=f"goal {limit_psf15:g} (sigma 1.5 px)")
        ax.set_xlabel(f"PSF sigma (px), {psf_rows[0]['size_px']} px images")
        ax.set_title("against the optics' blur", fontsize=10)
        ax.legend(fontsize=8)
    fig.suptitle("Image force against mesh truth, the study's 27 cases")
    return figure_png(fig)
