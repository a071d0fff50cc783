"""The honesty run's figure (true against stated error) and Markdown page (``validate
--honesty N --report``): the goals as rows, each flag's bound, the breakdown of the unmet
goals by the scenes' kinds, the confident wrong answers with their reproducers, and every
scene."""

from __future__ import annotations

import numpy as np

from ibs_force.honesty.report import (
    GOAL_CONFIDENT_WRONG,
    GOAL_FLAGGED_MAX,
    GOAL_MEDIAN_RATIO_MIN,
    WRONG_FACTOR,
    answered,
    confident_wrong,
    ratio,
    reproducer,
    truth_uncertain,
)

MET = {True: "met", False: "NOT met"}


def honesty_png(rows: list) -> bytes:
    """True against stated error (both over |F| of the truth, log-log), flagged and
    unflagged answers apart, the lines true = 1x and 3x stated: a PNG's bytes."""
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


def scene_words(r: dict) -> str:
    """A row's scene in a line: parts, range, lighting, sensor, camera."""
    d = r["scene"]
    cam = "apex" if d["camera_T_m"] is None else "offset " + ",".join(f"{v:.2f}" for v in d["camera_T_m"]) + " m"
    if r.get("mode") == "range":
        cam += ", one range"
    return (
        f"{'+'.join(d['parts'])}; z {d['com_T_m'][2]:.1f} m; {d['lighting']}; PSF {d['psf_sigma_px']:.2f} px, "
        f"noise {100 * d['noise']:.2f} %, bg {100 * d['background']:.1f} %, {d['bits']} bits; {cam}"
    )


def _f(v, fmt=".3g") -> str:
    return "-" if v is None else format(v, fmt)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def goal_rows(s: dict) -> list:
    """The issue's goals as rows (figure, value, goal, met): the share within 3x, the
    confident wrong count, the median true / stated, the share flagged and, per flag
    that states a share, whether it bounds the true error."""
    g, k3 = s["goals"], f"{WRONG_FACTOR:g}x"
    rows = [
        [
            f"share within {k3} stated",
            _pct(s["within"][k3]),
            f">= {100 * s['goal_share_3x']:g} %",
            g["share_within_3x"],
        ],
        [
            f"confident wrong (> {k3} stated, no flag, truth certain)",
            str(s["confident_wrong"]),
            f"<= {GOAL_CONFIDENT_WRONG}",
            g["confident_wrong"],
        ],
        [
            "median true / stated",
            "infinite" if s["median_ratio"] is None and s["answered"] else _f(s["median_ratio"]),
            f"> {GOAL_MEDIAN_RATIO_MIN:g}",
            g["median_ratio"],
        ],
        [
            "share of answers flagged",
            _pct(s["flagged_share"]),
            f"<= about {100 * GOAL_FLAGGED_MAX:g} %",
            g["flagged_share"],
        ],
    ]
    for name, v in s["flags"].items():
        if v["with_share"]:
            rows.append(
                [
                    f"`{name}`'s stated share bounds the true error",
                    f"{v['bounded']} of {v['with_share']}",
                    "every one",
                    v["bounded"] == v["with_share"],
                ]
            )
    return [[a, b, c, MET[bool(m)]] for a, b, c, m in rows]


def other_rows(s: dict) -> list:
    """The run's other figures (figure, value): scenes, the shares within 1x and 2x, the
    second truth's confident wrong count, the truth-uncertain count and the truths' gaps."""
    return [
        ["scenes (answered, refused)", f"{s['scenes']} ({s['answered']}, {s['failed']})"],
        *([f"true error within {k} stated 1-sigma", _pct(v)] for k, v in s["within"].items()),
        [
            "confident wrong against the second truth (exact method 3 on the mesh's projection)",
            str(s["confident_wrong_silhouette"]),
        ],
        ["truth uncertain (the truths apart by more than the stated error: not judged)", str(s["truth_uncertain"])],
        [
            "the two truths' gap, median and largest",
            f"{_f(s['truth_gap_median'])}, {_f(s['truth_gap_max'])} of |F|",
        ],
        ["the truth's last refinement step, largest", f"{_f(s['truth_self_gap_max'])} of |F|"],
        [
            "method 1 with ray visibility at its default rule against the truth, median and largest",
            f"{_f(s['rays_gap_median'])}, {_f(s['rays_gap_max'])} of |F|",
        ],
    ]


#: the breakdown's column per goal: header and the cell from a group's figures
_COLUMNS = {
    "share_within_3x": (
        f"within {WRONG_FACTOR:g}x (beyond)",
        lambda v: f"{_pct(v['share_within_3x'])} ({v['beyond_3x']})",
    ),
    "confident_wrong": ("confident wrong", lambda v: str(v["confident_wrong"])),
    "median_ratio": ("median true / stated", lambda v: _f(v["median_ratio"])),
    "flagged_share": ("flagged", lambda v: _pct(v["flagged_share"])),
    "flag_shares_bound": (
        "flag shares bounding the truth",
        lambda v: f"{v['flag_shares_bounding']} of {v['flag_shares']}" if v["flag_shares"] else "-",
    ),
}


def breakdown_md(s: dict) -> str:
    """The unmet goals' figures per group of scenes (``report.breakdown``), or a line
    saying every goal is met."""
    from ibs_force.cli.pages import md_table

    unmet = [k for k, met in s["goals"].items() if not met]
    if not unmet:
        return "Every goal is met."
    head = ["scenes", "answered", *(_COLUMNS[k][0] for k in unmet)]
    body = [[g, v["answered"], *(_COLUMNS[k][1](v) for k in unmet)] for g, v in s["breakdown"].items()]
    return (
        "A scene counts in each group it belongs to (its lighting, its PSF, its camera, each kind of its parts).\n\n"
        + md_table(head, body, right=set(range(1, len(head))))
    )


def _listing(rows: list, supersample: int) -> str:
    return (
        "\n\n".join(
            f"- scene {r['index']}: true {r['rel_error']:.3g} of |F|, {ratio(r):.3g} x stated (against the second "
            f"truth: {r['rel_error_silhouette']:.3g}; truths' gap {r['truth_gap']:.3g}); {scene_words(r)}\n\n"
            f'  ```\n  python -c "{reproducer(r, supersample)}"\n  ```'
            for r in rows
        )
        or "None."
    )


def honesty_page(prov: dict, title: str, summary: dict, rows: list, supersample: int) -> str:
    """``validate --honesty --report``'s Markdown: the stamp, the goals as rows, the run's
    other figures, each flag's bound, the breakdown of the unmet goals, the confident
    wrong and truth-uncertain answers with their reproducers, and every scene."""
    from ibs_force.cli.pages import md_table
    from ibs_force.cli.stamp import stamp_markdown

    s = summary
    flags = [
        [name, v["fired"], v["with_share"], f"{v['bounded']} of {v['with_share']}" if v["with_share"] else "-"]
        for name, v in s["flags"].items()
    ]
    every = [
        [
            r["index"],
            _f(r.get("rel_error")),
            _f(r.get("ratio")),
            _f(r["truth_gap"]),
            " ".join(r.get("flags", [])) or ("refused" if r["failed"] else "-"),
            r["n_faces"],
            scene_words(r),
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
            "image, or with `--range-only` one range), each estimated and compared with its truth: method 1 on "
            "the faces' exactly visible parts (each face's projection less where a nearer face covers it), its "
            "quadrature refined until two rules agree; the second truth is exact method 3 on the mesh's exact "
            "projection. A scene whose truths lie apart by more than the estimate's stated error is reported as "
            "truth uncertain and not counted as confident wrong. The true error is the largest force "
            "component's; the stated error is the estimate's 1-sigma per component.",
            "",
            "## Goals",
            "",
            md_table(["figure", "value", "goal", ""], goal_rows(s)),
            "",
            "## Other figures",
            "",
            md_table(["figure", "value"], other_rows(s)),
            "",
            "## Flags and the shares they state",
            "",
            "A flag that states a share of |F| bounds the truth when the true error over |F| is at most that share.",
            "",
            md_table(["flag", "fired", "stating a share", "share bounds the true error"], flags, right={1, 2})
            if flags
            else "No flag fired.",
            "",
            "## Where the unmet goals miss",
            "",
            breakdown_md(s),
            "",
            "## Confident wrong answers",
            "",
            _listing(confident_wrong(rows), supersample),
            "",
            "## Truth uncertain",
            "",
            _listing(truth_uncertain(rows), supersample),
            "",
            "## Every scene",
            "",
            md_table(
                ["scene", "true error / |F|", "true / stated", "truths' gap / |F|", "flags", "faces", "scene"],
                every,
                right={0, 1, 2, 3, 5},
            ),
            "",
        ]
    )
