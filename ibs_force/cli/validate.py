"""``ibs-force validate``: the study's 27 cases rendered, estimated and compared with mesh truth."""
from __future__ import annotations

import numpy as np

from ibs_force.estimator.camera import Camera, validation_camera
from ibs_force.estimator.estimate import estimate_force
from ibs_force.study import CASES
from ibs_force.estimator.thruster import Thruster
from ibs_force.study import rel_error


def validate(th: Thruster, sizes=(1024,), supersample: int = 4, lighting=None, sensor=None, progress=None,
             camera_for_size=validation_camera) -> list[dict]:
    """For each case and image size: image force, method 1, their relative error."""
    from ibs_force.render.images import Lighting, render_target
    from ibs_force.render.sensor import Sensor
    from ibs_force.render.targets import method1, study_target

    lighting = lighting or Lighting()
    sensor = sensor or Sensor()
    truth = {}
    rows = []
    for size in sizes:
        cam: Camera = camera_for_size(size)
        for c in CASES:
            tgt = study_target(c.target)
            key = (c.target, c.case)
            if key not in truth:
                truth[key] = method1(th, tgt, c.pose).force_N
            img = render_target(tgt, c.pose, cam, supersample=supersample, lighting=lighting, sensor=sensor)
            est = estimate_force(img, cam, th)
            rows.append({"target": c.target, "case": c.case, "size_px": int(size),
                         "force_N": {"image": est.force_N.tolist(), "method1": truth[key].tolist()},
                         "rel_error": rel_error(est.force_N, truth[key], th), "warnings": est.warnings})
            if progress:
                progress()
    return rows


def plot_errors(rows: list[dict], path, limit: float) -> None:
    """Error against image size, one line per case, the goal as a dashed line; PNG."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.estimator.io import atomic_write

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    floor = 1e-9
    for target, marker in (("cylinder", "o"), ("sphere", "s")):
        for case in sorted({r["case"] for r in rows if r["target"] == target}):
            rr = sorted((r for r in rows if r["target"] == target and r["case"] == case), key=lambda r: r["size_px"])
            ax.plot([r["size_px"] for r in rr], [max(r["rel_error"], floor) for r in rr], marker=marker,
                    lw=0.8, ms=3, alpha=0.7, color="C0" if target == "cylinder" else "C1")
    ax.axhline(limit, ls="--", color="k", lw=1, label=f"goal {limit:g} at 1024 px")
    ax.plot([], [], "o-", color="C0", label="cylinder cases")
    ax.plot([], [], "s-", color="C1", label="sphere cases")
    ax.set_xscale("log", base=2)
    sizes = sorted({r["size_px"] for r in rows})
    ax.set_xticks(sizes, [str(v) for v in sizes])
    ax.set_yscale("log")
    ax.set_xlabel("image size (px)")
    ax.set_ylabel("|F_image - F_method1|_max / |F|")
    ax.set_title(f"Image force against mesh truth, 27 cases (errors below {floor:g} drawn at it)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
