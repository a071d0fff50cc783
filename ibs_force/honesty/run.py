"""The honesty run: each drawn scene rendered, estimated and compared with method 1's mesh
truth (ray visibility), one row per scene."""

from __future__ import annotations

import numpy as np

from ibs_force.honesty.scenes import Scene, draw_scene

#: supersampling of the honesty run's renders
SUPERSAMPLE = 4


def render_scene(scene: Scene, th, supersample: int = SUPERSAMPLE):
    """The scene's image (h, w) uint8/uint16 and depth image (h, w) float32 m, or None at
    the apex; and its ``Camera``."""
    from ibs_force.render.images import render_target

    cam = scene.camera(th.alpha0_deg)
    kw = dict(supersample=supersample, lighting=scene.lighting, sensor=scene.sensor)
    if scene.depth is None:
        return render_target(scene.target(), scene.pose, cam, **kw), None, cam
    img, depth_m = render_target(scene.target(), scene.pose, cam, depth=scene.depth, **kw)
    return img, depth_m, cam


def estimate_scene(scene: Scene, th, supersample: int = SUPERSAMPLE):
    """``(image, Estimate)`` of a scene: what a reproducer gives back."""
    from ibs_force.estimator.estimate import estimate

    img, depth_m, cam = render_scene(scene, th, supersample)
    return img, estimate(img, cam, thruster=th, depth=depth_m)


def silhouette_truth(th, target, pose):
    """A second truth for the force (3,), N, frame T: exact method 3 on the mesh's exact
    central projection (``render.targets.mesh_silhouette_f``), no rays. Its gap to method 1
    (``truth_gap``) is how far the truth itself can be trusted on that scene."""
    from ibs_force.estimator.method3 import force_exact
    from ibs_force.render.targets import mesh_silhouette_f

    return force_exact(th, mesh_silhouette_f(th, target, pose))


def run_scene(scene: Scene, th, supersample: int = SUPERSAMPLE) -> dict:
    """One row: the scene, the image's force and method 1's (N, frame T), the largest
    component error (N) and over |F| (``study.rel_error``), the stated 1-sigma (N) and
    over |F| (floored alike), their ratio (None for a stated error of zero), the flags
    (with their stated shares) and the warnings. An estimate that raises is a row with
    ``failed`` (its message) and no figures. ``truth_gap``: method 1 against
    ``silhouette_truth`` over |F|; ``rel_error_silhouette``, ``ratio_silhouette``: the
    error against the latter, over |F| and over the stated error."""
    from ibs_force.render.targets import method1
    from ibs_force.study import abs_error, force_floor_N, rel_error

    target = scene.target()
    row = {
        "seed": scene.seed,
        "index": scene.index,
        "size_px": scene.size_px,
        "n_faces": int(len(target.faces)),
        "scene": scene.describe(),
        "failed": None,
    }
    ref = method1(th, target, scene.pose).force_N
    ref3 = silhouette_truth(th, target, scene.pose)
    row["truth_gap"] = rel_error(ref3, ref, th)
    try:
        _, est = estimate_scene(scene, th, supersample)
    except ValueError as exc:  # the estimator refused the image: not an answer
        row.update(force_N={"image": None, "method1": ref.tolist(), "silhouette": ref3.tolist()}, failed=str(exc))
        return row
    err_N = abs_error(est.force_N, ref)
    stated = float(est.force_err_N)
    row.update(
        force_N={"image": est.force_N.tolist(), "method1": ref.tolist(), "silhouette": ref3.tolist()},
        abs_error_N=err_N,
        rel_error=rel_error(est.force_N, ref, th),
        rel_error_silhouette=rel_error(est.force_N, ref3, th),
        ratio_silhouette=abs_error(est.force_N, ref3) / stated if stated > 0 else None,
        force_err_N=stated,
        stated_rel=stated / max(float(np.linalg.norm(ref)), force_floor_N(th)),
        ratio=err_N / stated if stated > 0 else None,  # None: no error bar at all
        flags=list(est.quality.flags),
        flag_details=[f.to_dict() for f in est.quality.flag_details],
        warnings=list(est.warnings),
    )
    return row


def run_honesty(n: int, seed: int, th, size_px: int = 512, supersample: int = SUPERSAMPLE, progress=None) -> list:
    """Rows of scenes 0 .. n-1 of ``seed`` at ``size_px`` (``run_scene``)."""
    rows = []
    for i in range(n):
        rows.append(run_scene(draw_scene(seed, i, size_px, th.alpha0_deg), th, supersample))
        if progress:
            progress()
    return rows
