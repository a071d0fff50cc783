"""The honesty run: each drawn scene rendered, estimated and compared with its truths
(``truth.scene_truth``), one row per scene."""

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


def com_range_m(scene: Scene, cam) -> float:
    """The target's CoM's range along the camera's optical axis, m: the one range a
    ``range_only`` estimate is given (what a laser range finder on the axis would give)."""
    return float(((np.asarray(scene.pose.com_T, float) - cam.t_T_cam) @ cam.R_T_from_cam)[2])


def estimate_scene(scene: Scene, th, supersample: int = SUPERSAMPLE):
    """``(image, Estimate)`` of a scene: what a reproducer gives back. A camera away from
    the apex gives its depth image, or with ``scene.range_only`` one range (``com_range_m``)."""
    from ibs_force.estimator.estimate import estimate

    img, depth_m, cam = render_scene(scene, th, supersample)
    if scene.range_only:
        return img, estimate(img, cam, thruster=th, range_m=com_range_m(scene, cam))
    return img, estimate(img, cam, thruster=th, depth=depth_m)


def _truth_fields(th, target, pose) -> tuple[dict, dict, object]:
    """A row's truth fields and truth forces (``run_scene``), and the ``truth.Truth``."""
    from ibs_force.honesty.truth import scene_truth
    from ibs_force.render.targets import method1
    from ibs_force.study import force_floor_N, rel_error

    truth = scene_truth(th, target, pose)
    rays = method1(th, target, pose).force_N
    norm = max(float(np.linalg.norm(truth.force_N)), force_floor_N(th))
    fields = {
        "truth_gap": truth.gap_N / norm,
        "truth_self_gap": truth.self_gap_N / norm,
        "truth_rules": truth.rules,
        "rays_gap": rel_error(rays, truth.force_N, th),
    }
    forces = {
        "method1": truth.force_N.tolist(),
        "silhouette": truth.silhouette_N.tolist(),
        "method1_rays": rays.tolist(),
    }
    return fields, forces, truth


def run_scene(scene: Scene, th, supersample: int = SUPERSAMPLE) -> dict:
    """One row: the scene, the image's force and the truths (N, frame T), the largest
    component error (N) and over |F| (``study.rel_error``), the stated 1-sigma (N) and
    over |F| (floored alike), their ratio (None for a stated error of zero), the flags
    (with their stated shares) and the warnings. An estimate that raises is a row with
    ``failed`` (its message) and no figures.

    The truth (``force_N["method1"]``) is method 1 on the exactly visible faces
    (``truth.scene_truth``); ``truth_self_gap`` its refinement's last step and
    ``truth_rules`` the rules used; ``force_N["silhouette"]`` the second truth and
    ``truth_gap`` the two truths' gap, both over |F|; ``truth_uncertain``: the truth's
    uncertainty (the larger of the two) exceeds the stated error, so the answer is not
    judged. ``force_N["method1_rays"]``: the library's method 1 (ray visibility at its
    default rule), ``rays_gap`` its error against the truth over |F|. ``mode``: "apex",
    "depth" or "range" (``scene.range_only``: the camera away from the apex given one range)."""
    from ibs_force.study import abs_error, force_floor_N, rel_error

    target = scene.target()
    row = {
        "seed": scene.seed,
        "index": scene.index,
        "size_px": scene.size_px,
        "mode": "apex" if scene.camera_T is None else ("range" if scene.range_only else "depth"),
        "n_faces": int(len(target.faces)),
        "scene": scene.describe(),
        "failed": None,
    }
    fields, forces, truth = _truth_fields(th, target, scene.pose)
    row.update(fields)
    ref, ref3 = truth.force_N, truth.silhouette_N
    try:
        _, est = estimate_scene(scene, th, supersample)
    except ValueError as exc:  # the estimator refused the image: not an answer
        row.update(force_N={"image": None, **forces}, failed=str(exc))
        return row
    err_N = abs_error(est.force_N, ref)
    stated = float(est.force_err_N)
    row.update(
        force_N={"image": est.force_N.tolist(), **forces},
        abs_error_N=err_N,
        rel_error=rel_error(est.force_N, ref, th),
        rel_error_silhouette=rel_error(est.force_N, ref3, th),
        ratio_silhouette=abs_error(est.force_N, ref3) / stated if stated > 0 else None,
        force_err_N=stated,
        stated_rel=stated / max(float(np.linalg.norm(ref)), force_floor_N(th)),
        ratio=err_N / stated if stated > 0 else None,  # None: no error bar at all
        truth_uncertain=bool(truth.uncertainty_N > stated),
        flags=list(est.quality.flags),
        flag_details=[f.to_dict() for f in est.quality.flag_details],
        warnings=list(est.warnings),
    )
    return row


#: how many draws ``scene_indices`` looks through per scene asked for, at most (a camera
#: away from the apex is drawn with ``scenes.P_OFFSET``)
MAX_DRAWS_PER_SCENE = 100


def scene_indices(seed: int, n: int, offset_only: bool = False, size_px: int = 512, alpha0_deg: float = 7.0) -> list:
    """Scenes 0 .. n-1 of ``seed``; with ``offset_only``, the first n whose camera is away
    from the apex (the others skipped, the indices kept: a reproducer still names them)."""
    if not offset_only:
        return list(range(n))
    out = []
    for i in range(MAX_DRAWS_PER_SCENE * n):
        if draw_scene(seed, i, size_px, alpha0_deg).camera_T is not None:
            out.append(i)
            if len(out) == n:
                break
    return out


def run_honesty(
    n: int,
    seed: int,
    th,
    size_px: int = 512,
    supersample: int = SUPERSAMPLE,
    progress=None,
    range_only: bool = False,
) -> list:
    """Rows (``run_scene``) of ``scene_indices(seed, n, range_only)`` at ``size_px``:
    with ``range_only``, n scenes whose camera is away from the apex, each given one
    range instead of its depth image."""
    rows = []
    for i in scene_indices(seed, n, range_only, size_px, th.alpha0_deg):
        rows.append(run_scene(draw_scene(seed, i, size_px, th.alpha0_deg, range_only), th, supersample))
        if progress:
            progress()
    return rows
