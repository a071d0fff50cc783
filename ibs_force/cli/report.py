"""Human-readable output: tables of the study's results and of benchmarks (``cli.console``:
rich's when installed, plain text otherwise)."""

from __future__ import annotations

import numpy as np

from ibs_force.cli.console import table
from ibs_force.cli.paper import STUDY_GRID_FZ
from ibs_force.study import rel_error


def _e(v: float) -> str:
    return f"{v: .4e}"


def _pct(v: float) -> str:
    return f"{100 * v:.4f}"


def _xyz(v) -> str:
    return ",".join(f"{x:g}" for x in v)


def paper_tables(con, results, th, rings, sectors, cut, te) -> None:
    """The study's Tables 3 to 6 (and 8 with ``te``) from ``paper.compute_all``'s results."""
    beam = f"self-similar beam, Te = {te:g} eV, for methods 1 and 2" if te is not None else "conical beam"
    cut_s = "cut at alpha0" if cut else "no cut"
    cyl = [r for r in results if r.case.target == "cylinder"]
    sph = [r for r in results if r.case.target == "sphere"]
    m3 = f"method 3 (I={rings}, J={sectors})"
    con.print(cylinder_forces(cyl, beam, cut_s, m3))
    con.print(cylinder_errors(cyl, th, m3))
    con.print(sphere_table(sph, th, cut, cut_s, m3))
    if cut:
        con.print("method 2 counts the whole beam (no cut): compare it with `--no-cut`.")
    if te is not None:
        con.print(selfsimilar_table(results, th, te))
    worst = max(rel_error(r.force["method3_exact"], r.force["method1"], th) for r in results)
    con.print(f"largest |exact method 3 - method 1| over |F|, all 27 cases: {worst:.2e}")


def cylinder_forces(cyl, beam: str, cut_s: str, m3: str):
    """Table 3: the cylinder's force by method 1, grid and exact method 3."""
    t = table(f"Table 3 - cylinder: force in T, N ({beam}; methods 1, 3 {cut_s})")
    for col in ("case", "B (m)", "angles (deg)", "method", "fx", "fy", "fz"):
        t.add_column(col, justify="right")
    methods = (("method1", "method 1"), ("method3", m3), ("method3_exact", "method 3 exact"))
    for r in cyl:
        c = r.case
        for i, (key, name) in enumerate(methods):
            first = i == 0
            t.add_row(
                str(c.case) if first else "",
                _xyz(c.pose.com_T) if first else "",
                _xyz(c.pose.angles_deg) if first else "",
                name,
                *map(_e, r.force[key]),
                end_section=i == len(methods) - 1,
            )
    return t


def cylinder_errors(cyl, th, m3: str):
    """Table 4: the cylinder's method 3 against method 1, and the study's grid fz."""
    t = table("Table 4 - cylinder: errors against method 1, % of |F| (largest component)")
    for col in ("case", "|F| (N)", m3, "method 3 exact", "study fz (I=20)"):
        t.add_column(col, justify="right")
    for r in cyl:
        ref = r.force["method1"]
        study = STUDY_GRID_FZ.get(r.case.case)
        t.add_row(
            str(r.case.case),
            _e(np.linalg.norm(ref)),
            _pct(rel_error(r.force["method3"], ref, th)),
            _pct(rel_error(r.force["method3_exact"], ref, th)),
            f"{study:.4g}" if study else "",
        )
    return t


def sphere_table(sph, th, cut: bool, cut_s: str, m3: str):
    """Tables 5 and 6: the sphere's force by every method and its error against method 1
    (method 2 is never cut: no error beside it when the others are)."""
    t = table(f"Tables 5, 6 - sphere: force in T, N (method 2 no cut; methods 1, 3 {cut_s}) and errors, % of |F|")
    for col in ("case", "B (m)", "method", "fx", "fz", "err vs method 1 %"):
        t.add_column(col, justify="right")
    methods = (("method1", "method 1"), ("method2", "method 2"), ("method3", m3), ("method3_exact", "method 3 exact"))
    for r in sph:
        ref = r.force["method1"]
        for i, (key, name) in enumerate(methods):
            F = r.force[key]
            err = "" if key == "method1" or (key == "method2" and cut) else _pct(rel_error(F, ref, th))
            t.add_row(
                str(r.case.case) if i == 0 else "",
                _xyz(r.case.pose.com_T) if i == 0 else "",
                name,
                _e(F[0]),
                _e(F[2]),
                err,
                end_section=i == len(methods) - 1,
            )
    return t


def selfsimilar_table(results, th, te: float):
    """Table 8: method 1 on the self-similar beam against method 3's conical beam."""
    t = table(f"Table 8 - Te = {te:g} eV: method 1 on the self-similar beam against method 3's conical beam")
    for col in ("target", "case", "method 1 fz", "method 3 exact fz", "difference, % of |F|"):
        t.add_column(col, justify="right")
    for r in results:
        ref = r.force["method1"]
        t.add_row(
            r.case.target,
            str(r.case.case),
            _e(ref[2]),
            _e(r.force["method3_exact"][2]),
            _pct(rel_error(r.force["method3_exact"], ref, th)),
        )
    return t


def convergence_tables(con, case, ref, rows) -> None:
    t = table(
        f"Tables 7, 9 - grid method 3 against I, {case.target} case {case.case} "
        f"(reference: exact method 3 {', '.join(_e(v) for v in ref)} N)"
    )
    for col in ("I", "J", "fx", "fy", "fz", "error % of |F|"):
        t.add_column(col, justify="right")
    for I, F, e in rows:
        t.add_row(str(I), str(2 * I), *map(_e, F), _pct(e))
    con.print(t)


def bench_report(con, out: dict) -> None:
    t = table("ibs-force bench (medians)")
    t.add_column("what")
    t.add_column("time", justify="right")
    t.add_column("note")
    for key, label, unit, note in out["_rows"]:
        if key in out:  # --quick leaves some out
            t.add_row(label, f"{out[key]:.4g} {unit}", note)
    con.print(t)
