"""How the stated error bar holds over the honesty run's rows: the summary, the confident
wrong answers with a reproducer each, a figure of true against stated error and a
Markdown page."""

from __future__ import annotations

import numpy as np

#: multiples of the stated 1-sigma the summary counts the true errors within
FACTORS = (1.0, 2.0, 3.0)
#: an answer is confidently wrong beyond this multiple of its stated 1-sigma with no flag
WRONG_FACTOR = 3.0
#: the issue's goals: share within WRONG_FACTOR x stated, confident wrong count, and the
#: median true / stated it must stay above (a bar far too wide says nothing)
GOAL_SHARE_3X = 0.95
GOAL_CONFIDENT_WRONG = 0
GOAL_MEDIAN_RATIO_MIN = 0.1


def answered(rows: list) -> list:
    """The rows whose estimate gave an answer (not ``failed``)."""
    return [r for r in rows if r["failed"] is None]


def ratio(r: dict, key: str = "ratio") -> float:
    """A row's true / stated error (``key``: "ratio" against method 1, "ratio_silhouette"
    against ``run.silhouette_truth``), infinite where it states none."""
    return float("inf") if r[key] is None else float(r[key])


def confident_wrong(rows: list, key: str = "ratio") -> list:
    """Answered rows whose true error (``ratio``'s ``key``) exceeds ``WRONG_FACTOR`` x the
    stated 1-sigma with no flag raised."""
    return [r for r in answered(rows) if ratio(r, key) > WRONG_FACTOR and not r["flags"]]


def flag_bounds(rows: list) -> dict:
    """Per flag name: scenes it fired on, how many of those stated a share of |F|, and on
    how many the largest stated share bounded the true error (``rel_error``, of |F|)."""
    out: dict = {}
    for r in answered(rows):
        for name in r["flags"]:
            shares = [d["share"] for d in r["flag_details"] if d["name"] == name and d["share"] is not None]
            s = out.setdefault(name, {"fired": 0, "with_share": 0, "bounded": 0})
            s["fired"] += 1
            if shares:
                s["with_share"] += 1
                s["bounded"] += int(r["rel_error"] <= max(shares))
    return dict(sorted(out.items()))


def summarize(rows: list) -> dict:
    """The run's figures: scenes, failures, shares of answers whose true error lies within
    1x, 2x, 3x the stated 1-sigma, the confident wrong count, the median true / stated, the
    share flagged (None for the three without answers), per-flag bounds (``flag_bounds``)
    and the goals met."""
    ok = answered(rows)
    ratios = np.array([ratio(r) for r in ok], float)
    n = len(ok)
    within = {f"{k:g}x": float(np.mean(ratios <= k)) if n else None for k in FACTORS}
    wrong = confident_wrong(rows)
    median = float(np.median(ratios)) if n else None
    s = {
        "scenes": len(rows),
        "answered": n,
        "failed": len(rows) - n,
        "within": within,
        "confident_wrong": len(wrong),
        "confident_wrong_silhouette": len(confident_wrong(rows, "ratio_silhouette")),
        "median_ratio": median,
        "flagged_share": float(np.mean([bool(r["flags"]) for r in ok])) if n else None,
        "flags": flag_bounds(rows),
        "truth_gap_max": max((r["truth_gap"] for r in rows), default=None),
        "truth_gap_median": float(np.median([r["truth_gap"] for r in rows])) if rows else None,
    }
    s["goals"] = {
        "share_within_3x": bool(n and within[f"{WRONG_FACTOR:g}x"] >= GOAL_SHARE_3X),
        "confident_wrong": bool(len(wrong) <= GOAL_CONFIDENT_WRONG),
        "median_ratio": bool(n and median > GOAL_MEDIAN_RATIO_MIN),
    }
    return s


def reproducer(row: dict, supersample: int) -> str:
    """Python that regenerates a row's image and estimate from its seed and index."""
    return (
        "from ibs_force.estimator.thruster import Thruster; "
        "from ibs_force.honesty.run import estimate_scene; "
        "from ibs_force.honesty.scenes import draw_scene; "
        f"img, est = estimate_scene(draw_scene({row['seed']}, {row['index']}, {row['size_px']}), Thruster(), "
        f"{supersample})"
    )


def honesty_png(rows: list) -> bytes:
    """True against stated error (both over |F| of method 1, log-log), flagged and unflagged
    answers apart, the lines true = 1x and 3x stated: a PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    floor = 1e-9
    fig, ax = plt.subplots(figsize=(7, 5.5), dpi=120)
    ok = answered(rows)
    for flagged, marker, colour, label in ((False, "o", "C0", "no flag"), (True, "^", "C1", "flagged")):
        rr = [r for r in ok if bool(r["flags"]) == flagged]
        x = [max(r["stated_rel"], floor) for r in rr]
        y = [max(r["rel_error"], floor) for r in rr]
        ax.scatter(x, y, marker=marker, color=colour, s=18, alpha=0.8, label=f"{label} ({len(rr)})")
    xs = [max(r["stated_rel"], floor) for r in ok] or [floor, 1.0]
    grid = np.geomspace(min(xs) / 3, max(xs) * 3, 50)
    ax.plot(grid, grid, "k-", lw=0.8, label="true = stated")
    ax.plot(grid, WRONG_FACTOR * grid, "k--", lw=0.8, label=f"true = {WRONG_FACTOR:g} x stated")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("stated 1-sigma / |F|")
    ax.set_ylabel("true error (largest component) / |F|")
    ax.set_title(f"Random scenes: true against stated error (values below {floor:g} drawn at it)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return figure_png(fig)


def _scene_words(r: dict) -> str:
    d = r["scene"]
    cam = "apex" if d["camera_T_m"] is None else "offset " + ",".join(f"{v:.2f}" for v in d["camera_T_m"]) + " m"
    return (
        f"{'+'.join(d['parts'])}; z {d['com_T_m'][2]:.1f} m; {d['lighting']}; PSF {d['psf_sigma_px']:.2f} px, "
        f"noise {100 * d['noise']:.2f} %, bg {100 * d['background']:.1f} %, {d['bits']} bits; {cam}"
    )


def _f(v, fmt=".3g") -> str:
    return "-" if v is None else format(v, fmt)


def honesty_page(prov: dict, title: str, summary: dict, rows: list, supersample: int) -> str:
    """``validate --honesty --report``'s Markdown: the stamp, the summary against the
    issue's goals, each flag's bound, the confident wrong answers with their reproducers,
    and every scene."""
    from ibs_force.cli.pages import md_table
    from ibs_force.cli.stamp import stamp_markdown

    s = summary
    met = {True: "met", False: "NOT met"}
    head = [
        ["scenes (answered, refused)", f"{s['scenes']} ({s['answered']}, {s['failed']})", ""],
        *([f"true error within {k} stated 1-sigma", f"{100 * v:.1f} %", ""] for k, v in s["within"].items()),
        ["", "", ""],
        [
            f"share within {WRONG_FACTOR:g}x",
            f"{100 * s['within'][f'{WRONG_FACTOR:g}x']:.1f} %",
            f">= {100 * GOAL_SHARE_3X:g} %: {met[s['goals']['share_within_3x']]}",
        ],
        [
            f"confident wrong (> {WRONG_FACTOR:g}x stated, no flag)",
            str(s["confident_wrong"]),
            f"<= {GOAL_CONFIDENT_WRONG}: {met[s['goals']['confident_wrong']]}",
        ],
        [
            "confident wrong against the second truth (exact method 3 on the mesh's projection)",
            str(s["confident_wrong_silhouette"]),
            "",
        ],
        [
            "median true / stated",
            f"{s['median_ratio']:.3g}",
            f"> {GOAL_MEDIAN_RATIO_MIN:g}: {met[s['goals']['median_ratio']]}",
        ],
        ["share of answers flagged", f"{100 * s['flagged_share']:.1f} %", ""],
        [
            "truth's own gap (method 1 against exact method 3 on the mesh's projection), median and largest",
            f"{_f(s['truth_gap_median'])}, {_f(s['truth_gap_max'])} of |F|",
            "",
        ],
    ]
    head = [h for h in head if h[0]]
    flags = [
        [name, v["fired"], v["with_share"], f"{v['bounded']} of {v['with_share']}" if v["with_share"] else "-"]
        for name, v in s["flags"].items()
    ]
    wrong = confident_wrong(rows)
    wrong_md = (
        "\n\n".join(
            f"- scene {r['index']}: true {r['rel_error']:.3g} of |F|, {ratio(r):.3g} x stated (against exact method 3 "
            f"on the mesh's projection: {r['rel_error_silhouette']:.3g}; truth gap {r['truth_gap']:.3g}); "
            f"{_scene_words(r)}\n\n"
            f'  ```\n  python -c "{reproducer(r, supersample)}"\n  ```'
            for r in wrong
        )
        or "None."
    )
    every = [
        [
            r["index"],
            _f(r.get("rel_error")),
            _f(r.get("ratio")),
            _f(r["truth_gap"]),
            " ".join(r.get("flags", [])) or ("refused" if r["failed"] else "-"),
            r["n_faces"],
            _scene_words(r),
        ]
        for r in rows
    ]
    return "\n".join(
        [
            f"# Honesty of the stated error: {title}",
            "",
            "Generated by `ibs-force validate --honesty N --report`; do not edit by hand.",
            "",
            stamp_markdown(prov),
            "",
            "Scenes drawn at random (composite meshes of boxes, thin panels, cylinders and truss bars; random "
            "pose within the beam, lighting, sensor, and sometimes a camera away from the apex with a depth "
            "image), each estimated and compared with method 1's mesh truth (ray visibility). The true error "
            "is the largest force component's; the stated error is the estimate's 1-sigma per component.",
            "",
            "## Summary",
            "",
            md_table(["figure", "value", "goal"], head),
            "",
            "## Flags and the shares they state",
            "",
            "A flag that states a share of |F| bounds the truth when the true error over |F| is at most that share.",
            "",
            md_table(["flag", "fired", "stating a share", "share bounds the true error"], flags, right={1, 2})
            if flags
            else "No flag fired.",
            "",
            "## Confident wrong answers",
            "",
            wrong_md,
            "",
            "## Every scene",
            "",
            md_table(
                ["scene", "true error / |F|", "true / stated", "truth gap / |F|", "flags", "faces", "scene"],
                every,
                right={0, 1, 2, 3, 5},
            ),
            "",
        ]
    )
