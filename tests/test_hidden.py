"""What the apex sees that a camera away from it cannot (``estimator.hidden``): occlusion
junctions and faces behind creases.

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

from ibs_force.estimator import hidden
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
    jump = hidden.jump_segments(o, CAM)
    assert jump.tolist() == [False, True, True, False, True, False]
    mid, gap = hidden.junction_gaps(o, jump)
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
    assert not hidden.jump_segments(_outline(np.full((6, 2), 50.0), p_T), CAM).any()
    p_T[3, 2] = 20.0
    o = _outline(np.full((6, 2), 50.0), p_T)
    assert hidden.jump_segments(o, CAM).tolist() == [False, False, True, True, False, False]
    uv = np.full((6, 2), 50.0)
    uv[2:5, 1] = 0.0  # vertices 2-4 on the top border
    assert not hidden.jump_segments(_outline(uv, p_T), CAM).any()
    err, count = hidden.junction_error(_outline(uv, p_T), CAM, TH, cut=True)
    assert count == 0 and not err.any()


@pytest.mark.parametrize("index, needed", [(3, True), (64, False)])
def test_junctions_state_what_the_apex_sees_behind_a_part(index, needed, monkeypatch):
    """Seed 7's scenes 3 and 64: with the junctions' error the truth lies within 3x the
    stated error, and the flag names the junctions. Without it, scene 3's truth lies beyond
    3x (before it was stated, with no flag at all: a confident wrong answer). Scene 64 was
    such a one too until its thin parts' depth was read from their edge
    (``offset.THIN_SAMPLES``): it now lies within 3x without the term as well."""
    pytest.importorskip("pyrender")
    from ibs_force.honesty.run import run_scene
    from ibs_force.honesty.scenes import draw_scene

    scene = draw_scene(7, index, 512)
    row = run_scene(scene, TH)
    assert row["mode"] == "depth" and row["failed"] is None
    assert row["ratio"] <= WRONG_FACTOR, row["ratio"]
    assert "hidden_parts" in row["flags"]
    assert any("occlusion junction" in d["message"] for d in row["flag_details"])
    monkeypatch.setattr(hidden, "JUNCTION_AREA_PER_GAP2", 0.0)
    before = run_scene(scene, TH)
    assert (before["ratio"] > WRONG_FACTOR) == needed, before["ratio"]
    assert not any("occlusion junction" in d["message"] for d in before["flag_details"])


def _two_sharp_edges(depth_span_m: float, width_span_m: float):
    """Two fitted sharp-edge vertices at 10 m, outward normals +x and -x (frame T), each its
    own segment, with the depth and width spans given; the camera 0.5 m along -x from the
    apex. Returns (outline, camera, lifted)."""
    cam = SimpleNamespace(t_T_cam=np.array([-0.5, 0.0, 0.0]), R_T_from_cam=np.eye(3), width=100, height=100)
    lifted = SimpleNamespace(
        p_T=np.array([[1.0, 0.0, 10.0], [-1.0, 0.0, 10.0]]),
        rho_m=np.zeros(2),
        fitted=np.ones(2, bool),
        depth_span_m=np.full(2, depth_span_m),
        width_span_m=np.full(2, width_span_m),
        frames=(None, np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])),
    )
    o = SimpleNamespace(lifted=lifted, iP=np.array([0, 1]), iQ=np.array([0, 1]), uv_px=np.full((2, 2), 50.0))
    return o, cam, lifted


def test_a_crease_s_shift_is_half_the_apex_s_angle_round_it_times_the_depth_behind():
    """Two sharp-edge vertices at 10 m, their outward normals +x and -x (frame T), the
    camera 0.5 m along -x from the apex: the apex lies off the camera towards +x, so it sees
    round the +x edge only, by delta = 0.5 m over the distance; the shift there is
    CREASE_SHARE delta s / z with s the depth span behind the vertex, and 0 at the other edge
    and at a rim."""
    o, cam, lifted = _two_sharp_edges(depth_span_m=0.3, width_span_m=0.5)
    p_T = lifted.p_T
    shift, _ = hidden.crease_shifts(o, cam)
    dist = np.linalg.norm(p_T[0] - cam.t_T_cam)
    assert shift[0] == pytest.approx(hidden.CREASE_SHARE * (0.5 / dist) * 0.3 / 10.0, rel=1e-12)
    assert shift[1] == 0.0
    lifted.rho_m = np.array([0.2, 0.0])  # a rim: its slide is the rim's, not a crease's
    assert not hidden.crease_shifts(o, cam)[0].any()


@pytest.mark.parametrize("index", [45, 98])
def test_faces_behind_creases_are_in_the_stated_error(index, monkeypatch):
    """Seed 13's scenes 45 (a truss bar) and 98 (three cylinders), a camera 1.1-1.3 m off
    the apex with depth: their rims are fitted as sharp edges, and the apex sees round them
    (the true error 3.5-5.6x the stated one without the creases' part, flagged
    ``hidden_parts`` for other reasons); with it, within 3x."""
    pytest.importorskip("pyrender")
    from ibs_force.honesty.run import run_scene
    from ibs_force.honesty.scenes import draw_scene

    scene = draw_scene(13, index, 512)
    row = run_scene(scene, TH)
    assert row["mode"] == "depth" and row["failed"] is None
    assert row["ratio"] <= WRONG_FACTOR, row["ratio"]
    monkeypatch.setattr(hidden, "CREASE_SHARE", 0.0)
    assert run_scene(scene, TH)["ratio"] > WRONG_FACTOR


def test_a_face_seen_face_on_beside_the_apex_bounds_a_side_behind_it():
    """The crease test's +x edge with the face inside it seen face-on (a depth span of 1 cm
    over a width span of 0.8 m: a tilt under delta) states a side behind it as deep as the
    face is wide: CREASE_SHARE (delta - tilt) 0.8 m / z; tilted beyond delta (a depth span
    of 0.3 m over the same width), none."""
    o, cam, lifted = _two_sharp_edges(depth_span_m=0.01, width_span_m=0.8)
    p_T = lifted.p_T
    delta = 0.5 / np.linalg.norm(p_T[0] - cam.t_T_cam)
    tilt = np.arctan2(0.01, 0.8)
    _, shift = hidden.crease_shifts(o, cam)
    assert shift[0] == pytest.approx(hidden.CREASE_SHARE * (delta - tilt) * 0.8 / 10.0, rel=1e-12)
    assert shift[1] == 0.0
    lifted.depth_span_m = np.array([0.3, 0.3])
    assert not hidden.crease_shifts(o, cam)[1].any()
