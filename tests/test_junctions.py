"""Occlusion junctions from a camera away from the apex (``estimator.junctions``).

References: a made-up outline whose gaps are known by construction; and two random
honesty scenes (seed 7, scenes 3 and 64: a box and a cylinder, a camera 0.5-1.3 m beside
the apex with depth) whose true errors, from the mesh truth, lay beyond 3x the stated one
with no flag before the junctions' error was stated. The factor 3 is the issue's
(``honesty.report.WRONG_FACTOR``).
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from types import SimpleNamespace

import numpy as np
import pytest

from ibs_force.estimator import junctions
from ibs_force.estimator.thruster import Thruster
from ibs_force.honesty.report import WRONG_FACTOR

TH = Thruster()


def _outline(uv_px, p_T):
    """A closed outline through the vertices in order (the target on the left), its
    f-plane points the vertices' central projection from the apex."""
    p_T = np.asarray(p_T, float)
    k = len(p_T)
    iP, iQ = np.arange(k), (np.arange(k) + 1) % k
    xy_f = TH.f * p_T[:, :2] / p_T[:, 2:3]
    return SimpleNamespace(
        xy_P=xy_f[iP], xy_Q=xy_f[iQ], iP=iP, iQ=iQ, uv_px=np.asarray(uv_px, float), lifted=SimpleNamespace(p_T=p_T)
    )


CAM = SimpleNamespace(t_T_cam=np.array([0.5, 0.0, 0.0]), width=100, height=100)


def test_a_run_of_jumps_is_one_junction_bridged_end_to_end():
    """Six vertices, the depth stepping from 10 m to 11 m over two segments (a mixed
    vertex between) and back in one: two junctions, the first's gap from the first jump
    segment's start to the second's end, the second's its own segment."""
    z = [10.0, 10.0, 10.5, 11.0, 11.0, 10.0]
    x = [0.0, 0.1, 0.12, 0.14, 0.3, 0.2]
    y = [0.0, 0.0, 0.05, 0.1, 0.2, 0.3]
    p_T = np.c_[x, y, z]
    o = _outline(np.full((6, 2), 50.0), p_T)
    jump = junctions.jump_segments(o, CAM)
    assert jump.tolist() == [False, True, True, False, True, False]
    mid, gap = junctions.junction_gaps(o, jump)
    xy_f = TH.f * p_T[:, :2] / p_T[:, 2:3]
    want = sorted([np.hypot(*(xy_f[3] - xy_f[1])), np.hypot(*(xy_f[5] - xy_f[4]))])
    np.testing.assert_allclose(sorted(gap), want, rtol=1e-12)
    assert len(mid) == 2


def test_depth_steps_below_the_jump_share_and_the_border_are_no_junction():
    """A surface receding smoothly (each step under ``offset.JUMP_SHARE``) has none; a
    jump between vertices on the image border is the frame's closure."""
    from ibs_force.estimator.offset import JUMP_SHARE

    z = 10.0 * (1 + 0.9 * JUMP_SHARE) ** np.array([0, 1, 2, 3, 2, 1])
    p_T = np.c_[[0.0, 0.1, 0.2, 0.3, 0.2, 0.1], [0.0, 0.0, 0.0, 0.1, 0.2, 0.1], z]
    assert not junctions.jump_segments(_outline(np.full((6, 2), 50.0), p_T), CAM).any()
    p_T[3, 2] = 20.0
    o = _outline(np.full((6, 2), 50.0), p_T)
    assert junctions.jump_segments(o, CAM).tolist() == [False, False, True, True, False, False]
    uv = np.full((6, 2), 50.0)
    uv[2:5, 1] = 0.0  # vertices 2-4 on the top border
    assert not junctions.jump_segments(_outline(uv, p_T), CAM).any()
    err, count = junctions.junction_error(_outline(uv, p_T), CAM, TH, cut=True)
    assert count == 0 and not err.any()


@pytest.mark.parametrize("index", [3, 64])
def test_junctions_state_what_the_apex_sees_behind_a_part(index, monkeypatch):
    """Seed 7's scenes 3 and 64: without the junctions' error the truth lies beyond 3x
    the stated error and nothing is flagged (a confident wrong answer); with it the truth
    lies within 3x, and the flag names the junctions."""
    pytest.importorskip("pyrender")
    from ibs_force.honesty.run import run_scene
    from ibs_force.honesty.scenes import draw_scene

    scene = draw_scene(7, index, 512)
    row = run_scene(scene, TH)
    assert row["mode"] == "depth" and row["failed"] is None
    assert row["ratio"] <= WRONG_FACTOR, row["ratio"]
    assert "hidden_parts" in row["flags"]
    assert any("occlusion junction" in d["message"] for d in row["flag_details"])
    monkeypatch.setattr(junctions, "JUNCTION_AREA_PER_GAP2", 0.0)
    before = run_scene(scene, TH)
    assert before["ratio"] > WRONG_FACTOR and not before["flags"], (before["ratio"], before["flags"])
