"""The honesty run (``ibs_force.honesty``, ``validate --honesty``): random composite scenes,
their rows against mesh truth and the summary of how the stated error holds."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from ibs_force.estimator.thruster import Thruster
from ibs_force.honesty.report import confident_wrong, reproducer, summarize
from ibs_force.honesty.run import estimate_scene, run_honesty
from ibs_force.honesty.scenes import KINDS, draw_scene

SEED, N, SIZE = 3, 6, 320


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


def test_rows_hold_truth_and_stated_error(rows):
    assert len(rows) == N
    assert [r["index"] for r in rows] == list(range(N))
    for r in rows:
        assert len(r["force_N"]["method1"]) == 3 and np.any(r["force_N"]["method1"])
        assert r["truth_gap"] >= 0
        if r["failed"] is None:
            assert r["force_err_N"] > 0 and np.isfinite(r["rel_error"])
            F, F1 = np.array(r["force_N"]["image"]), np.array(r["force_N"]["method1"])
            assert r["abs_error_N"] == pytest.approx(np.max(np.abs(F - F1)))
            assert r["ratio"] == pytest.approx(r["abs_error_N"] / r["force_err_N"])
            F3 = np.array(r["force_N"]["silhouette"])
            assert r["ratio_silhouette"] == pytest.approx(np.max(np.abs(F - F3)) / r["force_err_N"])
            assert set(r["flags"]) == {d["name"] for d in r["flag_details"] if d["name"]}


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
