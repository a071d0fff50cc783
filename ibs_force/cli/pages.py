"""Generated Markdown pages: ``validate --report`` and ``bench --report``, each from the run
just made, stamped with where its figures come from (``cli.stamp``)."""

from __future__ import annotations

import numpy as np

from ibs_force.cli.stamp import stamp_markdown


def md_cell(v) -> str:
    """A table cell's text: '|' escaped, no line breaks."""
    return " ".join(str(v).split()).replace("|", "\\|")


def md_table(header, rows, right=()) -> str:
    """A Markdown table; columns whose index is in ``right`` aligned right."""
    lines = ["| " + " | ".join(map(md_cell, header)) + " |"]
    lines.append("|" + "|".join("---:" if k in right else "---" for k in range(len(header))) + "|")
    lines += ["| " + " | ".join(map(md_cell, r)) + " |" for r in rows]
    return "\n".join(lines)


# --- validate -------------------------------------------------------------------------
def case_figures(r: dict) -> dict:
    """A validate row's figures: the error over |F| (method 1), the stated 1-sigma over
    |F| (None for a zero force), the largest component error over the stated error (None
    if it states none) and the naive baseline's error (None off the apex)."""
    Fi, F1 = np.asarray(r["force_N"]["image"]), np.asarray(r["force_N"]["method1"])
    norm = float(np.linalg.norm(F1))
    return {
        "error": r["rel_error"],
        "stated": r["force_err_N"] / norm if norm > 0 else None,
        "ratio": float(np.max(np.abs(Fi - F1))) / r["force_err_N"] if r["force_err_N"] > 0 else None,
        "naive": r["naive_rel_error"],
    }


def _e(v, fmt=".3e") -> str:
    return "-" if v is None else format(v, fmt)


def _group_title(r: dict) -> str:
    off = r["camera_offset_m"]
    where = "at the apex" if not any(off) else f"at {', '.join(f'{v:g}' for v in off)} m in T"
    mode = {"apex": "", "depth": ", depth image", "range": ", one range"}[r["mode"]]
    return f"{r['size_px']} x {r['size_px']} px, PSF sigma {r['psf_sigma_px']:g} px, camera {where}{mode}"


#: the columns of a validate group's table
CASE_HEADER = (
    "target",
    "case",
    "image fx (N)",
    "image fy (N)",
    "image fz (N)",
    "method 1 fx (N)",
    "method 1 fy (N)",
    "method 1 fz (N)",
    "error / |F|",
    "stated 1-sigma / |F|",
    "error / stated",
    "flags",
    "naive error / |F|",
    "warnings",
)


def case_table(rows: list) -> str:
    """One row per case: the forces, the error, the stated error, their ratio, the flags,
    the naive baseline and the number of warnings."""
    out = []
    for r in rows:
        f = case_figures(r)
        out.append(
            [
                r["target"],
                r["case"],
                *(f"{v:.6e}" for v in r["force_N"]["image"]),
                *(f"{v:.6e}" for v in r["force_N"]["method1"]),
                _e(f["error"]),
                _e(f["stated"]),
                _e(f["ratio"], ".3g"),
                " ".join(r.get("flags", [])) or "-",
                _e(f["naive"]),
                len(r["warnings"]),
            ]
        )
    return md_table(CASE_HEADER, out, right=set(range(1, 11)) | {12, 13})


def _worst(rows: list, key: str):
    """(value, "target case") of the row with the largest figure ``key``, or (None, "")."""
    vals = [(case_figures(r)[key], f"{r['target']} {r['case']}") for r in rows]
    vals = [v for v in vals if v[0] is not None]
    return max(vals) if vals else (None, "")


def validation_summary(rows: list, goal: tuple) -> str:
    """The worst case against its goal, the stated error's honesty, the naive baseline."""
    from ibs_force.tolerances import ERR_HONEST_FACTOR, ERR_HONEST_SHARE

    label, name, limit, applies = goal
    worst, where = _worst(rows, "error")
    if limit is None:
        verdict = label
    else:
        met = "met" if worst <= limit else "NOT met"
        verdict = f"<= {limit:g} ({name}, {label}): " + (met if applies else "not this run's setting")
    ratio, ratio_at = _worst(rows, "ratio")
    ratios = [case_figures(r)["ratio"] for r in rows]
    honest = sum(1 for q in ratios if q is not None and q <= ERR_HONEST_FACTOR)
    honest_goal = f">= {100 * ERR_HONEST_SHARE:g} % (ERR_HONEST_SHARE): "
    table = [
        ["largest error / |F|", f"{worst:.3e} ({where})", verdict],
        [
            "largest error / stated 1-sigma",
            f"{_e(ratio, '.3g')} ({ratio_at})",
            f"<= {ERR_HONEST_FACTOR:g} (ERR_HONEST_FACTOR)",
        ],
        [
            f"cases within {ERR_HONEST_FACTOR:g} x the stated error",
            f"{honest} of {len(rows)} ({100 * honest / len(rows):.1f} %)",
            honest_goal + ("met" if honest >= ERR_HONEST_SHARE * len(rows) else "NOT met"),
        ],
        ["cases flagged", str(sum(1 for r in rows if r.get("flags"))), ""],
        ["cases with warnings", str(sum(1 for r in rows if r["warnings"])), ""],
    ]
    naive, naive_at = _worst(rows, "naive")
    if naive is not None:
        table += [
            ["naive baseline (Otsu + findContours): largest error / |F|", f"{naive:.3e} ({naive_at})", "baseline"],
            ["largest error: naive / image", f"{naive / worst:.3g}" if worst > 0 else "-", "the baseline's over ours"],
        ]
    return md_table(("figure", "value", "goal"), table, right={1})


def validation_page(prov: dict, title: str, main_rows: list, every: list, goal: tuple) -> str:
    """The Markdown page of a validate run: the stamp, the summary of the main rows against
    ``goal`` ((label, tolerance's name, value or None, whether it applies)), a table per
    group of rows (size, PSF, camera offset, mode; the main rows first) and the warnings."""
    groups: dict = {}
    main_ids = {id(r) for r in main_rows}
    for r in main_rows + [r for r in every if id(r) not in main_ids]:
        groups.setdefault(_group_title(r), []).append(r)
    parts = [
        "# Validation: image against mesh truth",
        "",
        "Generated by `ibs-force validate --report`; do not edit by hand.",
        "",
        stamp_markdown(prov),
        "",
        f"The study's 27 cases rendered ({title}), estimated from the image and compared with mesh "
        "truth (method 1), forces in frame T. *error / |F|*: the largest component's error over "
        "method 1's |F|; *stated 1-sigma*: the estimate's own error per component; *error / stated*: "
        "the largest component's error over it; *naive*: Otsu's threshold and `cv2.findContours` "
        "polygons through exact method 3, for scale.",
        "",
        "## Summary",
        "",
        validation_summary(main_rows, goal),
    ]
    for name, rows in groups.items():
        parts += ["", f"## {name}", "", case_table(rows)]
    warned = [r for r in main_rows if r["warnings"]]
    if warned:
        parts += ["", "## Warnings", ""]
        parts += [f"- {r['target']} {r['case']}: {md_cell('; '.join(r['warnings']))}" for r in warned]
    return "\n".join(parts) + "\n"


# --- bench ----------------------------------------------------------------------------
def _unit(key: str) -> str:
    """A bench key's unit by its suffix."""
    for suffix, unit in (("_ms", "ms"), ("_us", "us"), ("_GB", "GB"), ("_s", "s")):
        if key.endswith(suffix):
            return unit
    return ""


def performance_page(prov: dict, out: dict, ratios: dict) -> str:
    """The Markdown page of a bench run: the stamp, every figure measured (with its unit
    and goal; figures the human table leaves out at the end), and each ratio against the
    same run's baseline (``ratios``: ratio key -> (numerator key, baseline key))."""
    rows = [r for r in out["_rows"] if r[0] in out]
    listed = {r[0] for r in rows}
    rows += [(k, "", _unit(k), "") for k in out if not k.startswith("_") and k not in listed]
    label = {k: (lab.strip() or k) for k, lab, _, _ in rows}
    figures = [[f"`{k}`", lab.strip(), f"{out[k]:.4g}", unit, note] for k, lab, unit, note in rows]
    ratio_rows = [
        [f"`{k}`", label.get(num, num), label.get(den, den), f"{out[k]:.4g}"]
        for k, (num, den) in ratios.items()
        if k in out
    ]
    parts = [
        "# Performance",
        "",
        "Generated by `ibs-force bench --report`; do not edit by hand.",
        "",
        stamp_markdown(prov),
        "",
        "Medians of repeated runs on the machine above; each ratio is taken against a baseline "
        "measured in the same run, so that it holds across machines where the times do not.",
        "",
        "## Figures",
        "",
        md_table(("key", "what", "value", "unit", "goal or role"), figures, right={2}),
        "",
        "## Ratios against this run's baselines",
        "",
        md_table(("ratio", "measured", "against", "value"), ratio_rows, right={3}),
    ]
    return "\n".join(parts) + "\n"
