"""The tracker on held-back scenes: random tumbling targets nobody designed for it.

``scenes.random_scene(seed)`` draws the body (a bus with panels and booms), its inertia,
attitude, body rates and drift, the beam, the camera (at the apex or beside it, with
depth), the sensor, the lighting and the depth noise; the seeds here were fixed before
the tracker ran on them, and nothing was tuned on them. The references are each
sequence's method-1 truth and simulated motion (``score``).

Fast: a few short, small scenes, asserting that the stated uncertainties are honest
(within 3 of the truth). Slow: more and longer scenes, asserting the same and printing
the figures the goals are stated in.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from ibs_force.tracking.scenes import random_scene
from ibs_force.tracking.score import evaluate

#: the held-back seeds: a small sample for the fast test, a larger one for the slow
FAST_SEEDS = (1001, 1002, 1003, 1004)
SLOW_SEEDS = tuple(range(1001, 1013))


def _honest(figs: list) -> dict:
    """Of a list of ``score`` figures: the pooled share of frames within 3 sigma, and
    each sum's and the CoM's largest error over its stated sigma (where any scene gives
    them)."""
    frames = np.array([f["frames"] for f in figs])
    shares = np.array([f["force_within_3sigma"] for f in figs])
    out = {"force_within_3sigma": float(shares @ frames / frames.sum())}
    out["impulse"] = max(f["impulse"]["over_sigma"] for f in figs)
    ang = [f["angular_impulse"]["over_sigma"] for f in figs if "angular_impulse" in f]
    com = [f["com_over_sigma"] for f in figs if "com_over_sigma" in f]
    if ang:
        out["angular_impulse"] = max(ang)
    if com:
        out["com"] = max(com)
    return out


@pytest.fixture(scope="module")
def fast_figures():
    return [evaluate(random_scene(s, size_px=128, n_frames=30))[1] for s in FAST_SEEDS]


def test_stated_uncertainties_are_honest_on_held_back_scenes(fast_figures):
    """Over the fast sample: >= 95 % of the frames' smoothed forces within 3 of their
    sigma of method 1's, and every scene's impulse within 3 of its sigma."""
    h = _honest(fast_figures)
    assert h["force_within_3sigma"] >= 0.95, h
    assert h["impulse"] <= 3.0, h
    assert h.get("angular_impulse", 0.0) <= 3.0 and h.get("com", 0.0) <= 3.0, h
    assert all(np.isfinite(f["impulse"]["rel_error"]) for f in fast_figures)


@pytest.mark.slow
def test_goals_on_held_back_scenes():
    """Over the slow sample (30 s at 256 px each): the stated uncertainties honest as in
    the fast test, where given the angular impulse's and the CoM's too; the figures of
    every goal printed (``pytest -s``) for the report."""
    figs = []
    for s in SLOW_SEEDS:
        _, f = evaluate(random_scene(s, size_px=256, n_frames=300))
        figs.append(f)
        print(s, f)
    h = _honest(figs)
    print("honesty", h)
    assert h["force_within_3sigma"] >= 0.95, h
    assert h["impulse"] <= 3.0, h
    assert h.get("angular_impulse", 0.0) <= 3.0 and h.get("com", 0.0) <= 3.0, h
