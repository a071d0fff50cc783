"""How the stated error bar holds over the honesty run's rows: the summary against the
issue's goals, its breakdown by the scenes' kinds, the confident wrong answers and a
reproducer for each (the figure and the page: ``page``)."""

from __future__ import annotations

import numpy as np

#: multiples of the stated 1-sigma the summary counts the true errors within
FACTORS = (1.0, 2.0, 3.0)
#: an answer is confidently wrong beyond this multiple of its stated 1-sigma with no flag
WRONG_FACTOR = 3.0
#: the issue's goals: share within WRONG_FACTOR x stated (every answer for one range:
#: "honest everywhere"), confident wrong count, the median true / stated it must stay
#: above (a bar far too wide says nothing), the share of answers flagged it must stay
#: under (flags no more often than before) and the share of a flag's stated shares that
#: bound the truth
GOAL_SHARE_3X = 0.95
GOAL_SHARE_3X_RANGE = 1.0
GOAL_CONFIDENT_WRONG = 0
GOAL_MEDIAN_RATIO_MIN = 0.1
GOAL_FLAGGED_MAX = 0.40
GOAL_FLAG_BOUNDS = 1.0
#: the breakdown's PSF bins (sigma, px) and camera distances from the apex (m)
PSF_BINS_PX = (0.5, 1.0)
OFFSET_BINS_M = (0.5,)


def answered(rows: list) -> list:
    """The rows whose estimate gave an answer (not ``failed``)."""
    return [r for r in rows if r["failed"] is None]


def ratio(r: dict, key: str = "ratio") -> float:
    """A row's true / stated error (``key``: "ratio" against the truth, "ratio_silhouette"
    against the second truth), infinite where it states none."""
    return float("inf") if r[key] is None else float(r[key])


def truth_uncertain(rows: list) -> list:
    """Answered rows whose two truths (or the truth's refinement) disagree by more than the
    estimate's stated error: not judged confident wrong."""
    return [r for r in answered(rows) if r.get("truth_uncertain")]


def confident_wrong(rows: list, key: str = "ratio") -> list:
    """Answered rows whose true error (``ratio``'s ``key``) exceeds ``WRONG_FACTOR`` x the
    stated 1-sigma with no flag raised, the truth itself not uncertain."""
    return [
        r for r in answered(rows) if ratio(r, key) > WRONG_FACTOR and not r["flags"] and not r.get("truth_uncertain")
    ]


def _stated_shares(r: dict) -> dict:
    """Per flag a row raised: the largest share of |F| it states, or None for none."""
    out: dict = {}
    for name in r["flags"]:
        shares = [d["share"] for d in r["flag_details"] if d["name"] == name and d["share"] is not None]
        out[name] = max(shares) if shares else None
    return out


def flag_bounds(rows: list) -> dict:
    """Per flag name: scenes it fired on, how many of those stated a share of |F|, and on
    how many the largest stated share bounded the true error (``rel_error``, of |F|)."""
    out: dict = {}
    for r in answered(rows):
        for name, share in _stated_shares(r).items():
            s = out.setdefault(name, {"fired": 0, "with_share": 0, "bounded": 0})
            s["fired"] += 1
            if share is not None:
                s["with_share"] += 1
                s["bounded"] += int(r["rel_error"] <= share)
    return dict(sorted(out.items()))


def goal_share_3x(rows: list) -> float:
    """The share within ``WRONG_FACTOR`` x stated the rows are held to: every answer where
    each is given one range (``GOAL_SHARE_3X_RANGE``), else ``GOAL_SHARE_3X``."""
    ok = answered(rows)
    return GOAL_SHARE_3X_RANGE if ok and all(r.get("mode") == "range" for r in ok) else GOAL_SHARE_3X


def _median(ratios: np.ndarray) -> float | None:
    """The median true / stated, None where there is none or it is infinite (more than
    half the answers state no error at all: JSON holds no infinity)."""
    m = float(np.median(ratios)) if len(ratios) else float("inf")
    return m if np.isfinite(m) else None


def _figures(rows: list) -> dict:
    """The goals' figures over some rows: answers, the share within ``WRONG_FACTOR`` x,
    the confident wrong count, the median true / stated, the share flagged, and the flag
    shares stated and bounding the truth (None where there is no answer)."""
    ok = answered(rows)
    n = len(ok)
    ratios = np.array([ratio(r) for r in ok], float)
    stated = [(r, v) for r in ok for v in _stated_shares(r).values() if v is not None]
    return {
        "answered": n,
        "beyond_3x": int(np.sum(ratios > WRONG_FACTOR)),
        "share_within_3x": float(np.mean(ratios <= WRONG_FACTOR)) if n else None,
        "confident_wrong": len(confident_wrong(rows)),
        "median_ratio": _median(ratios),
        "flagged_share": float(np.mean([bool(r["flags"]) for r in ok])) if n else None,
        "flag_shares": len(stated),
        "flag_shares_bounding": sum(r["rel_error"] <= v for r, v in stated),
    }


def _groups(r: dict) -> list:
    """The breakdown's groups a row belongs to, each (rank, name): its lighting, PSF bin,
    camera and the kinds of its parts (the rank orders them so, and within each)."""
    from ibs_force.honesty.scenes import KINDS

    d = r["scene"]
    psf = d["psf_sigma_px"]
    lo, hi = PSF_BINS_PX
    psf_bin = (
        (1, 0, f"PSF < {lo:g} px")
        if psf < lo
        else ((1, 1, f"PSF {lo:g}-{hi:g} px") if psf < hi else (1, 2, f"PSF >= {hi:g} px"))
    )
    if d["camera_T_m"] is None:
        cam = (2, 0, "camera at the apex")
    else:
        far = float(np.linalg.norm(d["camera_T_m"])) >= OFFSET_BINS_M[0]
        cam = (2, 1 + far, f"camera {'>=' if far else '<'} {OFFSET_BINS_M[0]:g} m from the apex")
    light = (0, 0, "sun") if d["lighting"].startswith("sun") else (0, 1, "uniform light")
    parts = [(3, KINDS.index(k), f"with a {k}") for k in set(d["parts"])]
    return [((c, k), name) for c, k, name in (light, psf_bin, cam, *parts)]


def breakdown(rows: list) -> dict:
    """The goals' figures (``_figures``) per group of scenes (``_groups``: lighting, PSF,
    camera, part kinds, in that order), to show where the misses are."""
    members: dict = {}
    for r in rows:
        if "scene" in r:
            for g in _groups(r):
                members.setdefault(g, []).append(r)
    return {name: _figures(members[(rank, name)]) for rank, name in sorted(members)}


def summarize(rows: list) -> dict:
    """The run's figures: scenes, failures, shares of answers whose true error lies within
    1x, 2x, 3x the stated 1-sigma, the confident wrong count (and against the second
    truth), the truth-uncertain count, the median true / stated, the share flagged (None
    for the three without answers), per-flag bounds (``flag_bounds``), the truths' gaps,
    the goals met and the ``breakdown``."""
    ok = answered(rows)
    ratios = np.array([ratio(r) for r in ok], float)
    n = len(ok)
    fig = _figures(rows)
    flags = flag_bounds(rows)

    def stat(key, f):
        v = [r[key] for r in rows if r.get(key) is not None]
        return float(f(v)) if v else None

    s = {
        "scenes": len(rows),
        "answered": n,
        "failed": len(rows) - n,
        "within": {f"{k:g}x": float(np.mean(ratios <= k)) if n else None for k in FACTORS},
        "confident_wrong": fig["confident_wrong"],
        "confident_wrong_silhouette": len(confident_wrong(rows, "ratio_silhouette")),
        "truth_uncertain": len(truth_uncertain(rows)),
        "median_ratio": fig["median_ratio"],
        "flagged_share": fig["flagged_share"],
        "flags": flags,
        "truth_gap_max": stat("truth_gap", max),
        "truth_gap_median": stat("truth_gap", np.median),
        "truth_self_gap_max": stat("truth_self_gap", max),
        "rays_gap_max": stat("rays_gap", max),
        "rays_gap_median": stat("rays_gap", np.median),
        "goal_share_3x": goal_share_3x(rows),
    }
    s["goals"] = {
        "share_within_3x": bool(n and fig["share_within_3x"] >= s["goal_share_3x"]),
        "confident_wrong": bool(fig["confident_wrong"] <= GOAL_CONFIDENT_WRONG),
        "median_ratio": bool(n) and (fig["median_ratio"] is None or fig["median_ratio"] > GOAL_MEDIAN_RATIO_MIN),
        "flagged_share": bool(n and fig["flagged_share"] <= GOAL_FLAGGED_MAX),
        "flag_shares_bound": all(v["bounded"] >= GOAL_FLAG_BOUNDS * v["with_share"] for v in flags.values()),
    }
    s["breakdown"] = breakdown(rows)
    return s


def reproducer(row: dict, supersample: int) -> str:
    """Python that regenerates a row's image and estimate from its seed and index (and,
    for a row given one range, ``range_only``)."""
    extra = ", range_only=True" if row.get("mode") == "range" else ""
    return (
        "from ibs_force.estimator.thruster import Thruster; "
        "from ibs_force.honesty.run import estimate_scene; "
        "from ibs_force.honesty.scenes import draw_scene; "
        f"img, est = estimate_scene(draw_scene({row['seed']}, {row['index']}, {row['size_px']}{extra}), Thruster(), "
        f"{supersample})"
    )
