"""``ibs-force truth``: methods 1 and 3 for any target (study shape or mesh file) at any pose."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator.frames import check_ahead_of_apex
from ibs_force.estimator.method3 import force_exact, torque_from_force
from ibs_force.study import Pose, get_case

#: how far a target may be from the apex, in times its size: farther, it spans about a pixel
#: of a narrow camera (fx of 1e4 px), and the ray caster's single precision (Embree: 6e-8 of
#: the distance) resolves its shape to no better than 1e-3 of it
TARGET_MAX_DISTANCE_PER_SIZE = 1e4


def resolve_target(
    spec: str, case: int | None, com, angles, com_M=None, scale: float = 1.0, scale_option: str = "scale"
):
    """(Target, Pose) from --target/--case/--com/--angles/--units. ``spec`` is cylinder,
    sphere or a mesh file's path (its coordinates times ``scale`` are metres; the option
    that gave it, ``scale_option``, is named in a refusal)."""
    from ibs_force.render.targets import load_target, study_target

    if spec in ("cylinder", "sphere"):
        target = study_target(spec)
    else:
        target = load_target(spec, com_M, scale, scale_option)
    if case is not None:
        if spec not in ("cylinder", "sphere"):
            raise ValueError("--case takes the study's targets (cylinder or sphere)")
        if com is not None or angles is not None:
            raise ValueError("give either --case or --com/--angles, not both")
        pose = get_case(spec, case).pose
    else:
        if com is None:
            raise ValueError("give --case K (study targets) or --com x,y,z")
        pose = Pose(tuple(com), tuple(angles or (0.0, 0.0, 0.0)))
    where = f"--com {','.join(f'{v:g}' for v in pose.com_T)}"
    size = float(np.ptp(target.V_M, axis=0).max())
    far = math.hypot(*pose.com_T)  # (no overflow)
    if far > TARGET_MAX_DISTANCE_PER_SIZE * size:
        raise ValueError(
            f"{where} places the target {far:.3g} m from the beam's apex, {far / size:.2g} times its size "
            f"({size:.3g} m): beyond {TARGET_MAX_DISTANCE_PER_SIZE:g} times, rounding loses its shape; bring it nearer"
        )
    try:
        check_ahead_of_apex(pose.to_T(target.V_M))
    except ValueError as exc:
        hint = f"; the mesh is {size:.3g} m across: is the file in millimetres (--units mm)?" if size > 50 else ""
        raise ValueError(f"{exc} at {where}" + hint) from None
    return target, pose


def truth(th, target, pose, cut: bool = True, what: str | None = None) -> dict:
    """Methods 1 and 3 on a target at a pose, and how far a faceted outline may put them
    from the curved body the mesh stands for (``facet_err_N``, ``facet_max_turn_deg``).
    ValueError naming the target (``what``, default its name) if they are not finite."""
    from ibs_force.render.targets import facet_error_N, mesh_silhouette_f, method1

    r1 = method1(th, target, pose, cut=cut)
    sil = mesh_silhouette_f(th, target, pose)
    F3 = force_exact(th, sil, cut=cut)
    facet_N, turn_deg = facet_error_N(th, target, pose, sil, cut=cut)
    com = np.asarray(pose.com_T, float)
    numbers = np.r_[r1.force_N, r1.torque_Nm, F3, np.ravel(facet_N)]
    if not np.all(np.isfinite(numbers)):  # never a NaN printed
        raise ValueError(
            f"{what or target.name} at --com {','.join(f'{v:g}' for v in pose.com_T)}: the force is not a finite "
            "number (NaN or infinity): the beam's parameters (--set) or the mesh's faces lie beyond what the "
            "models integrate"
        )
    return {
        "target": target.name,
        "com_m": list(map(float, pose.com_T)),
        "angles_deg": list(map(float, pose.angles_deg)),
        "cut": cut,
        "model": th.model,
        "force_N": {"method1": r1.force_N.tolist(), "method3_exact": F3.tolist()},
        "torque_Nm": {"method1": r1.torque_Nm.tolist(), "method3_exact": torque_from_force(com, F3).tolist()},
        "contours": len(sil),
        "front_faces": r1.n_front_faces,
        "facet_err_N": float(np.max(facet_N)),
        "facet_max_turn_deg": turn_deg,
    }
