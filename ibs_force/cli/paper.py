"""``ibs-force paper``: the study's tables, with our exact method 3 and method 1 beside them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibs_force.estimator.method2 import force_sphere_cap
from ibs_force.estimator.method3 import force_exact, force_grid, torque_from_force
from ibs_force.estimator.thruster import Thruster
from ibs_force.study import CASES, SPHERE, StudyCase, get_case, rel_error, study_silhouette_f

#: the study's grid-method-3 cylinder fz at I = 20 (physics notes §5, its Table 3)
STUDY_GRID_FZ = {3: 1.766e-2, 9: 2.745e-2}


@dataclass
class CaseResult:
    case: StudyCase
    force: dict  # method name -> (3,) N
    torque: dict  # method name -> (3,) N m

    def to_json(self) -> dict:
        return {
            "target": self.case.target,
            "case": self.case.case,
            "com_m": list(map(float, self.case.pose.com_T)),
            "angles_deg": list(map(float, self.case.pose.angles_deg)),
            "force_N": {k: v.tolist() for k, v in self.force.items()},
            "torque_Nm": {k: v.tolist() for k, v in self.torque.items()},
        }


def compute_case(
    case: StudyCase,
    th: Thruster,
    rings: int = 20,
    sectors: int | None = None,
    cut: bool = True,
    method1_thruster: Thruster | None = None,
) -> CaseResult:
    """All methods on one study case. Methods 1 and 3 cut at alpha0 unless ``cut`` is
    False; method 2 never cuts (the study's conventions). Method 1 uses
    ``method1_thruster`` (e.g. the self-similar beam) when given."""
    from ibs_force.render.targets import method1, study_target

    com = np.asarray(case.pose.com_T, float)
    sil = study_silhouette_f(case, th.f)
    force, torque = {}, {}
    r1 = method1(method1_thruster or th, study_target(case.target), case.pose, cut=cut)
    force["method1"], torque["method1"] = r1.force_N, r1.torque_Nm
    if case.target == "sphere":
        centre = case.pose.to_T(np.array([SPHERE.centre_M]))[0]
        force["method2"] = force_sphere_cap(method1_thruster or th, centre, SPHERE.radius)
    force["method3"] = force_grid(th, [sil], rings, sectors, cut=cut)
    force["method3_exact"] = force_exact(th, [sil], cut=cut)
    for k, F in force.items():
        if k != "method1":
            torque[k] = torque_from_force(com, F)
    return CaseResult(case, force, torque)


def compute_all(th: Thruster, progress=None, **kw) -> list[CaseResult]:
    out = []
    for c in CASES:
        out.append(compute_case(c, th, **kw))
        if progress:
            progress()
    return out


def convergence(th: Thruster, case: StudyCase, rings=(5, 10, 20, 40, 80, 160, 320), cut: bool = True):
    """Grid method 3 against I (J = 2I) and the exact variant: list of (I, F, error)."""
    sil = study_silhouette_f(case, th.f)
    ref = force_exact(th, [sil], cut=cut)
    rows = [(I, F, rel_error(F, ref, th)) for I in rings for F in [force_grid(th, [sil], I, cut=cut)]]
    return ref, rows


def default_convergence_case() -> StudyCase:
    return get_case("sphere", 11)
