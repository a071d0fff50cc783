"""The honesty run (``ibs_force.honesty``, ``validate --honesty``): random composite scenes,
their rows against mesh truth and the summary of how the stated error holds."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from ibs_force.estimator.method3 import signed_area
from ibs_force.estimator.thruster import Thruster
from ibs_force.honesty.report import GOAL_SHARE_3X_RANGE, confident_wrong, reproducer, summarize
from ibs_force.honesty.run import estimate_scene, run_honesty, run_scene, scene_indices
from ibs_force.honesty.scenes import KINDS, draw_scene
from ibs_force.honesty.truth import RULES, convex_parts, method1_visible, scene_truth, silhouette_truth, visible_pieces
from ibs_force.render.targets import mesh_silhouette_f, method1
from ibs_force.study import rel_error

SEED, N, SIZE = 3, 6, 320
#: the two truths (method 1 on the visible pieces, exact method 3 on the projection) agree
#: within this share of |F| on the honesty scenes: both are exact but for rounding
TRUTHS_AGREE_REL = 1e-10
#: seed 0's scene 9, where the library's method 1 (ray visibility, default rule) is off by
#: more than 1e-4 of |F| (a big face across the cut that the default polar rule
#: misjudges), and scene 23, where GEOS's floating overlay dropped a cover before the
#: covers were snapped to a grid
HARD_SCENES = ((0, 9), (0, 23))


@pytest.fixture(scope="module")
def rows():
    return run_honesty(N, SEED, Thruster(), SIZE)


def test_generator_is_deterministic_and_varied():
    a = [draw_scene(SEED, i, SIZE) for i in range(12)]
    b = [draw_scene(SEED, i, SIZE) for i in range(12)]
    for x, y in zip(a, b):
        assert x == y or x.describe() == y.describe()
        tx, ty = x.target(), y.target()
        assert np.array_equal(tx.V_M, ty.V_M) and np.array_equal(tx.faces, ty.faces)
    assert a[0].describe() != draw_scene(SEED + 1, 0, SIZE).describe()
    assert a[0].describe() == draw_scene(SEED, 0, 1024).describe()  # the size changes only the image
    kinds = {p.kind for s in a for p in s.parts}
    assert kinds <= set(KINDS) and len(kinds) >= 3
    for s in a:
        t = s.target()
        assert t.closed and not t.convex and len(t.faces) <= 3000
        assert np.all(s.pose.to_T(t.V_M)[:, 2] > 0)  # ahead of the apex


def test_truth_holds_where_the_default_quadrature_is_off():
    """Seed 0's scene 9: the default rule is off (method 1 with rays and on the visible
    pieces alike), the refined truth lies within TRUTHS_AGREE_REL of exact method 3."""
    th = Thruster()
    s = draw_scene(*HARD_SCENES[0])
    t = s.target()
    F3 = silhouette_truth(th, t, s.pose)
    assert rel_error(method1(th, t, s.pose).force_N, F3, th) > 1e-4
    V_T, faces = visible_pieces(th, t, s.pose)
    assert rel_error(method1_visible(th, V_T, faces, RULES[0]), F3, th) > 1e-5
    truth = scene_truth(th, t, s.pose)
    assert truth.rules >= 3  # refined past the first two rules, which disagree
    assert rel_error(truth.force_N, F3, th) <= TRUTHS_AGREE_REL
    assert truth.gap_N == pytest.approx(np.max(np.abs(truth.force_N - F3)), abs=1e-30)
    assert truth.uncertainty_N == max(truth.gap_N, truth.self_gap_N) and truth.self_gap_N < 1e-8 * np.linalg.norm(F3)


@pytest.mark.parametrize("seed, index", HARD_SCENES)
def test_visible_pieces_tile_the_silhouette(seed, index):
    """The visible pieces neither overlap nor leave a gap: their areas add up to the
    silhouette's (exact union of the projected faces), and method 1 on them to exact method 3."""
    th = Thruster()
    s = draw_scene(seed, index)
    t = s.target()
    V_T, faces = visible_pieces(th, t, s.pose)
    tri = V_T[faces]
    xy = th.f * tri[:, :, :2] / tri[:, :, 2:3]
    pieces = sum(abs(signed_area(x)) for x in xy)
    silhouette = sum(signed_area(c) for c in mesh_silhouette_f(th, t, s.pose))
    assert pieces == pytest.approx(silhouette, rel=1e-11)
    F = method1_visible(th, V_T, faces, RULES[2])
    assert rel_error(F, silhouette_truth(th, t, s.pose), th) <= TRUTHS_AGREE_REL


def test_convex_parts_and_a_part_that_hides_itself():
    """Each fragment of a scene is its own convex part; a ring (not convex: its inner wall
    hides itself) is labelled -1 and still gets both truths to agree."""
    import trimesh

    from ibs_force.render.targets import Target
    from ibs_force.study import Pose

    s = draw_scene(*HARD_SCENES[1])
    labels = convex_parts(s.target())
    assert sorted(np.unique(labels)) == list(range(len(s.parts)))
    ring = trimesh.creation.annulus(r_min=0.25, r_max=0.5, height=0.4, sections=24)
    target = Target("ring", np.asarray(ring.vertices), np.asarray(ring.faces), convex=False, outward=True)
    assert np.all(convex_parts(target) == -1)
    th = Thruster()
    truth = scene_truth(th, target, Pose((0.1, -0.05, 6.0), (35.0, 20.0, 0.0)))
    assert rel_error(truth.force_N, truth.silhouette_N, th) <= TRUTHS_AGREE_REL


def test_rows_hold_truth_and_stated_error(rows):
    assert len(rows) == N
    assert [r["index"] for r in rows] == list(range(N))
    for r in rows:
        assert len(r["force_N"]["method1"]) == 3 and np.any(r["force_N"]["method1"])
        assert 0 <= r["truth_gap"] <= TRUTHS_AGREE_REL and 0 <= r["truth_self_gap"]
        assert 2 <= r["truth_rules"] <= len(RULES) and r["rays_gap"] >= 0
        assert r["mode"] == ("apex" if r["scene"]["camera_T_m"] is None else "depth")
        if r["failed"] is None:
            assert r["force_err_N"] > 0 and np.isfinite(r["rel_error"])
            F, F1 = np.array(r["force_N"]["image"]), np.array(r["force_N"]["method1"])
            assert r["abs_error_N"] == pytest.approx(np.max(np.abs(F - F1)))
            assert r["ratio"] == pytest.approx(r["abs_error_N"] / r["force_err_N"])
            F3 = np.array(r["force_N"]["silhouette"])
            assert r["ratio_silhouette"] == pytest.approx(np.max(np.abs(F - F3)) / r["force_err_N"])
            assert set(r["flags"]) == {d["name"] for d in r["flag_details"] if d["name"]}
            assert r["truth_uncertain"] is False  # the truths agree far below any stated error


def test_summary_recomputed_from_rows(rows):
    s = summarize(rows)
    ok = [r for r in rows if r["failed"] is None]
    q = [r["abs_error_N"] / r["force_err_N"] for r in ok]
    assert s["scenes"] == N and s["answered"] == len(ok) and s["failed"] == N - len(ok)
    for k in (1, 2, 3):
        assert s["within"][f"{k}x"] == pytest.approx(sum(v <= k for v in q) / len(ok))
    wrong = [r["index"] for r in ok if r["abs_error_N"] > 3 * r["force_err_N"] and not r["flags"]]
    assert [r["index"] for r in confident_wrong(rows)] == wrong and s["confident_wrong"] == len(wrong)
    wrong3 = [r["index"] for r in ok if r["ratio_silhouette"] > 3 and not r["flags"]]
    assert s["confident_wrong_silhouette"] == len(wrong3)
    assert s["median_ratio"] == pytest.approx(float(np.median(q)))
    assert s["flagged_share"] == pytest.approx(sum(bool(r["flags"]) for r in ok) / len(ok))
    for name, v in s["flags"].items():
        assert v == _flag_counts(ok, name)
    assert s["goals"]["confident_wrong"] == (len(wrong) == 0)


def _flag_counts(ok: list, name: str) -> dict:
    """A flag's counts recomputed: scenes it fired on, those stating a share, those whose
    true error the largest stated share bounds."""
    fired = [r for r in ok if name in r["flags"]]
    shares = [[d["share"] for d in r["flag_details"] if d["name"] == name and d["share"] is not None] for r in fired]
    stated = [(r, max(sh)) for r, sh in zip(fired, shares) if sh]
    return {"fired": len(fired), "with_share": len(stated), "bounded": sum(r["rel_error"] <= sh for r, sh in stated)}


def test_summary_on_rows_made_up():
    """Shares and the confident-wrong rule on rows whose answers are known."""

    def row(i, ratio, flags=(), share=None):
        return {
            "index": i,
            "seed": 0,
            "size_px": 64,
            "failed": None,
            "ratio": ratio,
            "ratio_silhouette": ratio,
            "rel_error": 0.01 * (ratio or 1.0),
            "abs_error_N": ratio,
            "force_err_N": 1.0,
            "truth_gap": 0.0,
            "flags": list(flags),
            "flag_details": [{"name": f, "message": "", "share": share} for f in flags],
        }

    rows = [row(0, 0.5), row(1, 1.5), row(2, 2.5), row(3, 10.0), row(4, 10.0, ["thin_parts"], 0.05), row(5, None)]
    rows.append({"index": 6, "failed": "refused", "truth_gap": 0.0})
    s = summarize(rows)
    assert (s["scenes"], s["answered"], s["failed"]) == (7, 6, 1)
    assert s["within"] == {"1x": 1 / 6, "2x": 2 / 6, "3x": 3 / 6}
    assert [r["index"] for r in confident_wrong(rows)] == [3, 5]  # no error bar at all is confidently wrong too
    assert s["confident_wrong"] == s["confident_wrong_silhouette"] == 2
    assert s["flags"] == {"thin_parts": {"fired": 1, "with_share": 1, "bounded": 0}}  # 0.1 of |F| > 0.05
    assert s["flagged_share"] == pytest.approx(1 / 6)


def _made_up(i, ratio, flags=(), share=None, light="uniform", psf=0.2, cam=None, parts=("box",), **kw):
    """A row whose answer is known: rel_error 0.01 x ratio, stated 0.01 of |F|."""
    return {
        "index": i,
        "seed": 0,
        "size_px": 64,
        "mode": "apex" if cam is None else "depth",
        "failed": None,
        "ratio": ratio,
        "ratio_silhouette": ratio,
        "rel_error": 0.01 * ratio,
        "rel_error_silhouette": 0.01 * ratio,
        "abs_error_N": ratio,
        "force_err_N": 1.0,
        "stated_rel": 0.01,
        "truth_gap": 0.0,
        "truth_uncertain": False,
        "flags": list(flags),
        "flag_details": [{"name": f, "message": "", "share": share} for f in flags],
        "n_faces": 12,
        "scene": {
            "parts": list(parts),
            "com_T_m": [0.0, 0.0, 7.0],
            "lighting": light,
            "psf_sigma_px": psf,
            "noise": 0.0,
            "background": 0.0,
            "bits": 8,
            "camera_T_m": cam,
        },
        **kw,
    }


def test_goals_breakdown_and_truth_uncertain_on_rows_made_up():
    """An answer whose truths disagree is not confidently wrong; the goals and their
    breakdown by lighting, PSF, camera and part kinds count what the rows hold."""
    from ibs_force.cli.stamp import provenance
    from ibs_force.honesty.page import honesty_page

    rows = [
        _made_up(0, 10.0, truth_uncertain=True),  # would be confidently wrong: its truth is not sure
        _made_up(1, 10.0, light="sun, ambient 0.050", psf=1.2, parts=("truss", "panel")),
        _made_up(2, 0.5, ["thin_parts"], 0.001, cam=[1.0, 0.0, 0.0]),  # its share 0.1 % < 0.5 % true
        _made_up(3, 0.05, parts=("cylinder",)),
    ]
    s = summarize(rows)
    assert [r["index"] for r in confident_wrong(rows)] == [1] and s["truth_uncertain"] == 1
    assert s["flagged_share"] == 0.25 and s["median_ratio"] == pytest.approx(5.25)
    assert s["goals"] == {
        "share_within_3x": False,
        "confident_wrong": False,
        "median_ratio": True,
        "flagged_share": True,  # 25 % <= 40 %
        "flag_shares_bound": False,
    }
    b = s["breakdown"]
    assert list(b) == [
        "sun",
        "uniform light",
        "PSF < 0.5 px",
        "PSF >= 1 px",
        "camera at the apex",
        "camera >= 0.5 m from the apex",
        "with a box",
        "with a panel",
        "with a cylinder",
        "with a truss",
    ]
    assert b["sun"]["confident_wrong"] == 1 and b["uniform light"]["confident_wrong"] == 0
    assert b["uniform light"]["answered"] == 3 and b["uniform light"]["beyond_3x"] == 1
    assert b["PSF >= 1 px"]["answered"] == 1 and b["PSF < 0.5 px"]["answered"] == 3
    assert b["camera >= 0.5 m from the apex"] == {
        "answered": 1,
        "beyond_3x": 0,
        "share_within_3x": 1.0,
        "confident_wrong": 0,
        "median_ratio": 0.5,
        "flagged_share": 1.0,
        "flag_shares": 1,
        "flag_shares_bounding": 0,
    }
    assert b["with a truss"]["answered"] == b["with a panel"]["answered"] == 1 and b["with a box"]["answered"] == 2
    page = honesty_page(provenance(["validate"]), "made up", s, rows, 4)
    assert "| share of answers flagged | 25.0 % | <= about 40 % | met |" in page
    assert "| `thin_parts`'s stated share bounds the true error | 0 of 1 | every one | NOT met |" in page
    # the breakdown shows the unmet goals only
    assert "| scenes | answered | within 3x (beyond) | confident wrong | flag shares bounding the truth |" in page
    assert "| sun | 1 | 0.0 % (1) | 1 | - |" in page
    assert page.count("- scene 0:") == 1 and page.count("- scene 1:") == 1  # truth uncertain, confident wrong


def test_range_rows_are_held_to_every_answer_and_reproduced():
    rows = [_made_up(i, 1.0, cam=[0.8, 0.0, 0.0], mode="range") for i in range(3)]
    assert summarize(rows)["goal_share_3x"] == GOAL_SHARE_3X_RANGE == 1.0
    assert summarize(rows + [_made_up(3, 1.0)])["goal_share_3x"] == 0.95
    assert reproducer(rows[0], 4).endswith("draw_scene(0, 0, 64, range_only=True), Thruster(), 4)")
    assert reproducer(_made_up(3, 1.0), 4).endswith("draw_scene(0, 3, 64), Thruster(), 4)")


def test_reproducer_regenerates_image_and_estimate(rows):
    """A reproducer, run in a new process, gives back the image byte for byte and the estimate."""
    r = (confident_wrong(rows) or [r for r in rows if r["failed"] is None])[0]
    code = reproducer(r, 4) + (
        "; import hashlib, json, sys; "
        "digest = hashlib.sha256(img.tobytes()).hexdigest(); "
        "sys.stdout.write(json.dumps([digest, est.force_N.tolist(), est.force_err_N]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    digest, force_N, err_N = json.loads(out.stdout)
    img, est = estimate_scene(draw_scene(r["seed"], r["index"], r["size_px"]), Thruster(), 4)
    assert digest == hashlib.sha256(img.tobytes()).hexdigest()
    assert force_N == r["force_N"]["image"] == est.force_N.tolist()
    assert err_N == r["force_err_N"]


def test_cli_honesty_json(cli, tmp_path):
    report, plot = tmp_path / "honesty.md", tmp_path / "honesty.png"
    code, out, err = cli("validate", "--honesty", 4, "--json", "--size", 256, "--report", report, "--plot", plot)
    assert code == 0, err
    obj = json.loads(out)
    assert len(obj["scenes"]) == 4 and obj["summary"]["scenes"] == 4
    assert obj["summary"] == summarize(obj["scenes"])
    assert all(r["size_px"] == 256 for r in obj["scenes"])
    text = report.read_text()
    assert text.startswith("# Honesty of the stated error") and "validate --honesty 4" in text
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_honesty_table(cli):
    code, out, err = cli("validate", "--honesty", 1, "--size", 128, "--seed", 7)
    assert code == 0, err
    assert "1 scenes of seed 7 at 128 px" in out and "confident wrong" in out


#: the range sample: the first RANGE_N scenes of RANGE_SEED whose camera is away from the
#: apex, each given one range (the CoM's along the camera's axis)
RANGE_SEED, RANGE_N = 5, 6


def test_scene_indices_pick_the_cameras_away_from_the_apex():
    idx = scene_indices(RANGE_SEED, RANGE_N, offset_only=True)
    assert len(idx) == RANGE_N and idx == sorted(idx)
    assert all(draw_scene(RANGE_SEED, i).camera_T is not None for i in idx)
    skipped = set(range(idx[-1])) - set(idx)
    assert skipped and all(draw_scene(RANGE_SEED, i).camera_T is None for i in skipped)
    assert scene_indices(RANGE_SEED, 4) == [0, 1, 2, 3]
    from dataclasses import replace

    assert draw_scene(RANGE_SEED, idx[0], range_only=True) == replace(draw_scene(RANGE_SEED, idx[0]), range_only=True)
    assert draw_scene(RANGE_SEED, min(skipped), range_only=True).range_only is False  # nothing to give at the apex


def test_range_only_is_honest_on_a_fixed_sample():
    """``--range`` at close range: every answer on the sample within 3x its stated error
    (the issue's goal: honest everywhere), each flagged ``range_only`` with its share."""
    rows = run_honesty(RANGE_N, RANGE_SEED, Thruster(), SIZE, range_only=True)
    assert [r["mode"] for r in rows] == ["range"] * RANGE_N
    ok = [r for r in rows if r["failed"] is None]
    assert len(ok) >= RANGE_N - 1
    for r in ok:
        assert "range_only" in r["flags"]
        assert [d["share"] > 0 for d in r["flag_details"] if d["name"] == "range_only"] == [True]
    s = summarize(rows)
    assert s["goal_share_3x"] == GOAL_SHARE_3X_RANGE
    assert s["within"]["3x"] >= GOAL_SHARE_3X_RANGE, [(r["index"], r["ratio"]) for r in ok]


def test_range_only_covers_parts_at_their_own_depths():
    """Seed 0's scene 4 (two panels on three truss bars, 0.6 m off the apex) under uniform
    light through an ideal sensor: its outline's parts lie from 1.4 m nearer to 0.7 m
    farther than the range, where moving the whole outline nearer or farther hardly moves
    the force. The range model's share covers each part at its own depth: it bounds the
    true error, and the answer lies within 3x its stated error (the whole-outline model
    alone stated 0.4 % against 8 % true)."""
    from dataclasses import replace

    from ibs_force.render.images import Lighting
    from ibs_force.render.sensor import Sensor

    scene = replace(draw_scene(0, 4, SIZE, range_only=True), lighting=Lighting("uniform", 0.8), sensor=Sensor(bits=16))
    r = run_scene(scene, Thruster())
    assert r["rel_error"] > 0.02, "the range no longer costs force: the test cannot fail"
    (share,) = [d["share"] for d in r["flag_details"] if d["name"] == "range_only"]
    assert r["rel_error"] <= share
    assert r["ratio"] <= 3.0


def test_cli_honesty_range_only(cli):
    code, out, err = cli("validate", "--honesty", 2, "--range-only", "--size", 128, "--seed", 7, "--json")
    assert code == 0, err
    scenes = json.loads(out)["scenes"]
    assert [r["mode"] for r in scenes] == ["range", "range"]
    assert all(r["scene"]["camera_T_m"] is not None for r in scenes)


@pytest.mark.parametrize("n", ["0", "-3"])
def test_cli_honesty_bad_count(cli, n):
    code, out, err = cli("validate", "--honesty", n)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--honesty" in err


def test_cli_honesty_refuses_camera_offset(cli):
    code, out, err = cli("validate", "--honesty", 2, "--camera-offset", "0.5,0,0")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--camera-offset" in err


@pytest.mark.slow
def test_honesty_24_scenes():
    """The mechanics over more scenes (the figures are measured, not asserted: see docs/honesty.md)."""
    rows = run_honesty(24, 0, Thruster(), 512)
    s = summarize(rows)
    print(json.dumps({k: v for k, v in s.items() if k != "flags"}, indent=1), json.dumps(s["flags"], indent=1))
    assert s["scenes"] == 24 and s["answered"] + s["failed"] == 24
    for v in list(s["within"].values()) + [s["flagged_share"]]:
        assert 0 <= v <= 1
    assert s["within"]["1x"] <= s["within"]["2x"] <= s["within"]["3x"]
