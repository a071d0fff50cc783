"""The depth and range paths at frame rate: compiled stages held to the numpy steps they
replaced, ``estimate_stream``, and the bench's stream figures.

References: the numpy implementations of the depth path's stages as they were before
they were compiled (kept here, ``ref_*``), run through the same pipeline by swapping
them in; the force held within FORCE_SAME_REL of |F|, the error estimate likewise, the
flags and warnings the same.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from dataclasses import replace

import numpy as np
import pytest

from ibs_force.estimator import _offset_kernels, offset
from ibs_force.estimator.contour import estimate_levels, silhouette
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import render_target
from ibs_force.render.sensor import DepthSensor, Sensor
from ibs_force.render.targets import study_target
from ibs_force.study import get_case, offset_camera

TH = Thruster()
#: the compiled stages against the numpy ones: the same sums in another order
FORCE_SAME_REL = 1e-9
NOISY = DepthSensor(noise_m=0.01, step_m=0.001)
BESIDE, AHEAD = (0.5, 0.0, 0.0), (0.0, 0.0, 0.6)
#: (target, case, camera place, size, depth sensor, image sensor): clean and noisy depth,
#: beside and ahead, a real camera, a crease the apex sees (cylinder 3: hidden_parts)
FRAMES = {
    "sphere11": ("sphere", 11, BESIDE, 512, DepthSensor(), Sensor()),
    "cyl9_noisy_real": ("cylinder", 9, BESIDE, 512, NOISY, Sensor.real_camera()),
    "cyl3_noisy": ("cylinder", 3, BESIDE, 512, NOISY, Sensor()),
    "cyl9_ahead_noisy": ("cylinder", 9, AHEAD, 512, NOISY, Sensor()),
}


@pytest.fixture(scope="module")
def frames():
    out = {}
    for name, (target, no, c_T, size, depth, sensor) in FRAMES.items():
        case = get_case(target, no)
        cam = offset_camera(size, TH.alpha0_deg, c_T, case.pose.com_T)
        img, depth_m = render_target(study_target(target), case.pose, cam, sensor=sensor, depth=depth)
        out[name] = (cam, img, depth_m)
    return out


# --- the numpy steps the kernels replaced ---------------------------------------------------
def ref_depth_samples(cam, uv_px, n_out_px, depth_m, s_px):
    h, w = depth_m.shape
    ij = np.rint(uv_px[:, None, :] - s_px[None, :, None] * n_out_px[:, None, :]).astype(np.int64)
    inside = (ij[..., 0] >= 0) & (ij[..., 0] < w) & (ij[..., 1] >= 0) & (ij[..., 1] < h)
    ij[..., 0] = np.clip(ij[..., 0], 0, w - 1)
    ij[..., 1] = np.clip(ij[..., 1], 0, h - 1)
    z = np.where(inside, depth_m[ij[..., 1], ij[..., 0]], np.nan).astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    X = offset._rays_cam(cam, ij.reshape(-1, 2).astype(np.float64)).reshape(*ij.shape[:2], 3)
    return X * np.where(ok, z, 0.0)[..., None], ok


def ref_depth_profiles(X, ok, d_C, n_s, jump_share):
    a = np.einsum("nmk,nk->nm", X, d_C)
    e = -np.einsum("nmk,nk->nm", X, n_s)
    ok = ok & (e > 0)
    prev = np.where(ok, a, np.nan)
    idx = np.where(ok, np.arange(a.shape[1])[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    last = np.take_along_axis(prev, idx, axis=1)
    last = np.concatenate([last[:, :1], last[:, :-1]], axis=1)
    jump = ok & np.isfinite(last) & (np.abs(a - last) > jump_share * np.abs(a))
    return a, e, ok & (np.cumsum(jump, axis=1) == 0)


def ref_profiles(cam, uv_px, n_out_px, depth_m, d_C, n_s, s0_px=offset.DEPTH_S0_PX):
    X, seen = ref_depth_samples(cam, uv_px, n_out_px, depth_m, s0_px + np.arange(offset.DEPTH_SAMPLES))
    a, e, ok = ref_depth_profiles(X, seen, d_C, n_s, offset.JUMP_SHARE)
    return a, e, seen, ok, X[:, : offset.REACH_SAMPLES], (a / cam.K[0, 0]) ** 2 / 12.0


def _ref_line_fits(x, a, m, c):
    """a = p + q x over the samples m (n, w) of each row (c (n,) of them): p, q, sigma, p's sigma."""
    sx, sy, sxx, sxy = ((v * m).sum(axis=1) for v in (x, a, x * x, x * a))
    det = c * sxx - sx * sx
    det = np.where(np.abs(det) <= 1e-300, np.inf, det)
    q = (c * sxy - sx * sy) / det
    p = (sy - q * sx) / np.maximum(c, 1)
    sig = np.sqrt((((a - p[:, None] - q[:, None] * x) ** 2) * m).sum(axis=1) / np.maximum(c - 2, 1))
    return p, q, sig, sig * np.sqrt(np.maximum(sxx / det, 0.0))


def ref_window_fits(e, a, ok, var_e, w, iterations):
    """The rim's circle (Gauss-Newton from the sqrt profile) and the sharp edge's line over
    each row's first w samples, the better kept: (n, 4) a0, rho, sigma, a0's sigma; counts (n,)."""
    m = ok[:, :w].astype(float)
    E, A, V = e[:, :w], a[:, :w], var_e[:, :w]
    c = m.sum(axis=1)
    p_r, q_r, _, _ = _ref_line_fits(np.sqrt(np.maximum(E, 0.0)), A, m, c)
    p_e, _, sig_e, psig_e = _ref_line_fits(E, A, m, c)
    a0, rho = p_r, np.maximum(0.5 * q_r * q_r, 1e-6)

    def residual(a0, rho):
        root = np.sqrt(np.maximum(2 * rho[:, None] * E - E * E, 1e-18))
        return A - (a0[:, None] - root + 0.5 * (rho * rho)[:, None] / root**3 * V), -E / root

    M11, det = np.zeros(len(c)), np.full(len(c), np.inf)
    for _ in range(iterations):
        r, J1 = residual(a0, rho)
        M01, M11, b0, b1 = (
            (J1 * m).sum(axis=1),
            (J1 * J1 * m).sum(axis=1),
            (r * m).sum(axis=1),
            (J1 * r * m).sum(axis=1),
        )
        det = c * M11 - M01 * M01
        det = np.where(np.abs(det) <= 1e-300, np.inf, det)
        a0, rho = a0 + (M11 * b0 - M01 * b1) / det, np.maximum(rho + (c * b1 - M01 * b0) / det, 1e-6)
    sig_c = np.sqrt(((residual(a0, rho)[0] ** 2) * m).sum(axis=1) / np.maximum(c - 2, 1))
    circle = (q_r < 0) & (sig_c < sig_e) & (c >= 3)
    out = np.where(
        circle[:, None],
        np.c_[a0, rho, sig_c, sig_c * np.sqrt(np.maximum(M11 / det, 0.0))],
        np.c_[p_e, np.zeros(len(c)), sig_e, psig_e],
    )
    return np.where((c >= 2)[:, None], out, np.nan), c.astype(np.int64)


def ref_fit_profiles(e, a, ok, var_e):
    """Every window fitted, then the longest accepted (the selection as it was)."""
    W = offset.DEPTH_WINDOWS
    both = [ref_window_fits(e, a, ok, var_e, w, offset.RIM_ITERATIONS) for w in W]
    fits, counts = np.stack([f for f, _ in both], axis=1), np.stack([c for _, c in both], axis=1)
    jn = W.index(offset.NOISE_WINDOW)
    full = counts[:, jn] >= offset.NOISE_WINDOW
    sig_ref = max(
        float(np.median(fits[full, jn, 2])) if np.any(full) else 0.0,
        offset.DEPTH_FLOOR_SHARE * float(np.nanmedian(np.where(ok, a, np.nan))) if ok.any() else 0.0,
    )
    chosen = np.full(len(a), -1)
    for j in range(len(W)):
        chosen[(chosen < 0) & (counts[:, j] >= 2) & (fits[:, j, 2] <= offset._window_accept(W[j]) * sig_ref)] = j
    for j in reversed(range(len(W))):
        chosen[(chosen < 0) & (counts[:, j] >= 2)] = j
    return fits, counts, chosen, sig_ref


def ref_rim_refit(e, a, ok, var_e, rho, window):
    use = ok & (np.arange(a.shape[1])[None, :] < window[:, None]) & (rho > 0)[:, None]
    root = np.sqrt(np.maximum(2 * rho[:, None] * e - e * e, 1e-18))
    model = -root + 0.5 * rho[:, None] ** 2 / root**3 * var_e
    cnt = use.sum(axis=1)
    a0 = np.where(use, a - model, 0.0).sum(axis=1) / np.maximum(cnt, 1)
    res = np.where(use, a - model - a0[:, None], 0.0)
    return a0, np.sqrt((res * res).sum(axis=1) / np.maximum(cnt - 1, 1)), cnt


def ref_apex_outwardness(X, ok, R, t, xy, n_f):
    S_T = X @ R.T + t
    z = np.where(ok, S_T[..., 2], 1.0)
    xy_s = S_T[..., :2] / np.where(z > 1e-9, z, 1.0)[..., None]
    return np.where(ok & (z > 1e-9), np.einsum("nmk,nk->nm", xy_s - xy[:, None, :], n_f), -np.inf)


def ref_smooth_along(uv_px, rhos):
    from scipy.spatial import cKDTree

    k = min(offset.SMOOTH_K, len(uv_px))
    dist, idx = cKDTree(uv_px).query(uv_px, k=k, distance_upper_bound=offset.SMOOTH_PX)
    dist, idx = dist.reshape(len(uv_px), k), idx.reshape(len(uv_px), k)
    near = np.isfinite(dist)
    return [_offset_kernels.rim_median(np.where(near, idx, 0), near, np.nan_to_num(r, nan=0.0)) for r in rhos]


def use_references(monkeypatch):
    """The depth path with the numpy steps in place of the kernels."""
    monkeypatch.setattr(offset, "_depth_samples", ref_depth_samples)
    monkeypatch.setattr(offset, "_depth_profiles", ref_profiles)
    monkeypatch.setattr(offset, "_fit_profiles", ref_fit_profiles)
    monkeypatch.setattr(offset, "_smooth_along", ref_smooth_along)
    monkeypatch.setattr(_offset_kernels, "rim_refit", ref_rim_refit)
    monkeypatch.setattr(_offset_kernels, "apex_outwardness", ref_apex_outwardness)


def outline_of(cam, img):
    sil = silhouette(img, estimate_levels(img, None))
    uv, _, _, n_out = offset.contour_vertices(sil.P_px, sil.Q_px)
    return uv, n_out


# --- the stages -------------------------------------------------------------------------------
def test_vertex_normals_as_the_numpy_sums(frames):
    for name in ("sphere11", "cyl9_noisy_real"):
        cam, img, _ = frames[name]
        sil = silhouette(img, estimate_levels(img, None))
        uv, iP, iQ, n_out = offset.contour_vertices(sil.P_px, sil.Q_px)
        d = sil.Q_px - sil.P_px
        seg_out = np.c_[d[:, 1], -d[:, 0]]
        starts, ends = np.full(len(uv), -1), np.full(len(uv), -1)
        starts[iP], ends[iQ] = np.arange(len(iP)), np.arange(len(iQ))
        acc = np.zeros((len(uv), 2))
        for own, step in ((iP, starts[iQ]), (iQ, ends[iP])):
            k = np.arange(len(iP))
            for _ in range(offset.NORMAL_STEPS):
                ok = k >= 0
                np.add.at(acc, own[ok], seg_out[k[ok]])
                k = np.where(ok, step[np.maximum(k, 0)], -1)
        assert np.all(np.linalg.norm(acc, axis=1) > 0)
        np.testing.assert_array_equal(n_out, acc / np.linalg.norm(acc, axis=1)[:, None])  # the same sums in order


@pytest.mark.parametrize("distorted", [False, True])
def test_depth_samples_read_the_same_pixels(frames, distorted):
    cam, img, depth_m = frames["cyl9_noisy_real"]
    uv, n_out = outline_of(cam, img)
    if distorted:  # the rays from the per-camera table of the inverse lens model
        cam = replace(cam, dist=np.array([-0.2, 0.05, 4e-4, -3e-4, 0.0]))
    s = offset.DEPTH_S0_PX + np.arange(offset.DEPTH_SAMPLES, dtype=np.float64)
    for s_px in (s, -s, np.array([0.0, 0.5, 1.0])):  # inside, outside, the edge's own pixels
        X, ok = offset._depth_samples(cam, uv, n_out, depth_m, s_px)
        X_ref, ok_ref = ref_depth_samples(cam, uv, n_out, depth_m, s_px)
        assert ok_ref.any() if s_px[-1] > 0 else not ok_ref.all()
        np.testing.assert_array_equal(ok, ok_ref)
        np.testing.assert_allclose(X, X_ref, rtol=1e-14, atol=0)
        for other in (np.float64, np.float16):  # one compiled version reads every float type
            X_o, ok_o = offset._depth_samples(cam, uv, n_out, depth_m.astype(other), s_px)
            X_r, ok_r = ref_depth_samples(cam, uv, n_out, depth_m.astype(other), s_px)
            np.testing.assert_array_equal(ok_o, ok_r)
            np.testing.assert_allclose(X_o, X_r, rtol=1e-14, atol=0)


def test_profiles_fits_and_refit_as_the_numpy_steps(frames):
    cut = []
    for name in ("sphere11", "cyl3_noisy", "cyl9_ahead_noisy"):
        cam, img, depth_m = frames[name]
        uv, n_out = outline_of(cam, img)
        d_C, n_s = offset.edge_frames(cam, uv, n_out)
        a, e, seen, ok, X, var_e = offset._depth_profiles(cam, uv, n_out, depth_m, d_C, n_s)
        a_r, e_r, seen_r, ok_r, X_r, var_e_r = ref_profiles(cam, uv, n_out, depth_m, d_C, n_s)
        np.testing.assert_allclose(var_e, var_e_r, rtol=1e-13)
        np.testing.assert_array_equal(seen, seen_r)
        np.testing.assert_allclose(X, X_r, rtol=1e-14, atol=0)
        np.testing.assert_array_equal(ok, ok_r)
        cut.append(np.count_nonzero(ok) < np.count_nonzero(seen))  # the jumps and e > 0 cut some
        np.testing.assert_allclose(a, a_r, rtol=1e-14)
        np.testing.assert_allclose(e, e_r, rtol=1e-12, atol=1e-15)
        fits, counts, chosen, sig_ref = offset._fit_profiles(e, a, ok, var_e)
        fits_r, counts_r, chosen_r, sig_ref_r = ref_fit_profiles(e, a, ok, var_e)
        assert sig_ref == pytest.approx(sig_ref_r, rel=1e-9)
        np.testing.assert_array_equal(chosen, chosen_r)
        rows = np.arange(len(a))
        jn = offset.DEPTH_WINDOWS.index(offset.NOISE_WINDOW)
        for j in (np.maximum(chosen, 0), np.maximum(chosen, jn)):  # the fits lift_with_depth reads
            np.testing.assert_array_equal(counts[rows, j], counts_r[rows, j])
            np.testing.assert_array_equal(fits[rows, j, 1] > 0, fits_r[rows, j, 1] > 0)  # rim or edge
            # the sums in another order: the same to 1e-9 but on the few fits over nearly
            # degenerate samples (a handful of pixels at a corner), which keep 1e-2
            got, ref = fits[rows, j], fits_r[rows, j]
            same = np.isclose(got, ref, rtol=1e-9, atol=1e-15, equal_nan=True).all(axis=1)
            assert same.mean() > 0.999, (name, np.flatnonzero(~same))
            np.testing.assert_allclose(got, ref, rtol=1e-2, atol=1e-12)
        window = np.asarray(offset.DEPTH_WINDOWS)[np.maximum(chosen, 0)]
        rho = np.where(fits_r[rows, np.maximum(chosen, 0), 1] > 0, fits_r[rows, np.maximum(chosen, 0), 1], 0.0)
        rho = np.nan_to_num(rho)
        got, ref = _offset_kernels.rim_refit(e, a, ok, var_e, rho, window), ref_rim_refit(e, a, ok, var_e, rho, window)
        np.testing.assert_array_equal(got[2], ref[2])
        rim = rho > 0
        assert rim.any()
        np.testing.assert_allclose(got[0][rim], ref[0][rim], rtol=1e-13)
        np.testing.assert_allclose(got[1][rim], ref[1][rim], rtol=1e-9, atol=1e-15)
    assert any(cut)


def test_rim_radius_smoothed_over_the_same_neighbours(frames):
    rng = np.random.default_rng(3)
    # a straight edge of vertices a quarter pixel apart: the 48th and 49th nearest are as far
    line = np.c_[0.25 * np.arange(600), np.full(600, 7.0)]
    for uv in [line, *(outline_of(*frames[n][:2])[0] for n in ("sphere11", "cyl9_ahead_noisy", "cyl3_noisy"))]:
        rho = np.where(rng.random(len(uv)) < 0.6, rng.random(len(uv)), np.where(rng.random(len(uv)) < 0.5, 0.0, np.nan))
        rho2 = np.where(rng.random(len(uv)) < 0.3, 0.0, rng.random(len(uv)))
        got, ref = offset._smooth_along(uv, (rho, rho2)), ref_smooth_along(uv, (rho, rho2))
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
        assert np.any(got[0] > 0) and np.any(got[0] == 0)  # rims and edges
    _, tie = _offset_kernels.rim_medians(line, np.zeros((1, len(line))), offset.SMOOTH_K, offset.SMOOTH_PX)
    assert tie[30:-30].all()  # the tree's query decided there


def test_lifted_outline_as_with_the_numpy_steps(frames, monkeypatch):
    cam, img, depth_m = frames["cyl3_noisy"]
    uv, n_out = outline_of(cam, img)
    new = offset.lift_with_depth(cam, uv, n_out, depth_m)
    use_references(monkeypatch)
    ref = offset.lift_with_depth(cam, uv, n_out, depth_m)
    assert np.any(ref.reach_f > 0)  # the crease the apex sees is reached
    for name in ("fitted", "band", "mismatch_px"):
        np.testing.assert_array_equal(getattr(new, name), getattr(ref, name))
    for name in ("p_T", "p_apex_T", "rho_m", "sigma_m", "xy_f", "reach_f", "rho_rel_err"):
        np.testing.assert_allclose(getattr(new, name), getattr(ref, name), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", list(FRAMES))
@pytest.mark.parametrize("mode", ["depth", "range"])
def test_estimate_as_with_the_numpy_steps(frames, monkeypatch, name, mode):
    cam, img, depth_m = frames[name]
    kw = {"depth": depth_m} if mode == "depth" else {"range_m": float(np.nanmedian(depth_m))}
    new = estimate(img, cam, thruster=TH, **kw)
    with monkeypatch.context() as m:
        use_references(m)
        ref = estimate(img, cam, thruster=TH, **kw)
    normF = np.linalg.norm(ref.force_N)
    assert normF > 0
    assert np.linalg.norm(new.force_N - ref.force_N) <= FORCE_SAME_REL * normF
    assert new.force_err_N == pytest.approx(ref.force_err_N, rel=FORCE_SAME_REL)
    assert new.quality.flags == ref.quality.flags
    assert new.warnings == ref.warnings
    if name == "cyl3_noisy" and mode == "depth":
        assert "hidden_parts" in new.quality.flags


# --- streams ----------------------------------------------------------------------------------
def test_estimate_stream_one_estimate_per_frame_and_errors_in_place(frames):
    import ibs_force
    from ibs_force.estimator.stream import FrameError, estimate_stream

    assert ibs_force.estimate_stream is estimate_stream
    cam, img, depth_m = frames["sphere11"]
    feed = [(img, depth_m), (img, depth_m[:-1]), img, (img, depth_m), (img, np.full_like(depth_m, 7.0))]
    out = list(estimate_stream(iter(feed), cam, thruster=TH, range_m=5.0))
    assert len(out) == 5
    assert isinstance(out[1], FrameError) and out[1].index == 1 and out[1].kind == "ValueError"
    assert "depth" in out[1].error
    assert isinstance(out[4], FrameError) and "disagrees" in out[4].error
    one = estimate(img, cam, thruster=TH, depth=depth_m)
    np.testing.assert_array_equal(out[0].force_N, one.force_N)
    np.testing.assert_array_equal(out[3].force_N, one.force_N)
    assert out[0].force_err_N == one.force_err_N
    np.testing.assert_array_equal(out[2].force_N, estimate(img, cam, thruster=TH, range_m=5.0).force_N)
    assert "range_only" in out[2].quality.flags and "range_only" not in out[0].quality.flags
    assert out[1].to_dict()["frame"] == 1


def test_estimate_stream_reads_a_camera_file_once(frames, tmp_path, monkeypatch):
    from ibs_force.estimator import camera as camera_mod
    from ibs_force.estimator.camera import save_camera
    from ibs_force.estimator.stream import estimate_stream

    cam, img, depth_m = frames["sphere11"]
    save_camera(cam, tmp_path / "cam.json")
    calls = []
    real = camera_mod.load_camera
    monkeypatch.setattr(camera_mod, "load_camera", lambda p: calls.append(p) or real(p))
    out = list(estimate_stream([(img, depth_m)] * 3, tmp_path / "cam.json", thruster=TH))
    assert len(calls) == 1 and len(out) == 3
    assert all(np.array_equal(o.force_N, out[0].force_N) for o in out)


def test_distorted_camera_rays_kept_per_camera_for_the_pixels_read(frames):
    from ibs_force.estimator.camera import pixels_to_normalised

    cam, img, depth_m = frames["sphere11"]
    lens = replace(cam, dist=np.array([-0.2, 0.05, 4e-4, -3e-4, 0.0]))
    rays = offset._pixel_rays(lens)
    assert rays is offset._pixel_rays(lens) and rays.shape == (cam.height, cam.width, 2)
    assert np.isnan(rays).all()  # none inverted before a frame reads them
    uv, n_out = outline_of(cam, img)
    offset._depth_samples(lens, uv, n_out, depth_m, offset.DEPTH_S0_PX + np.arange(offset.DEPTH_SAMPLES))
    done = np.isfinite(rays[..., 0])
    assert 0.01 < done.mean() < 0.5  # the returns along the outline's normals only
    jj, ii = np.nonzero(done)
    np.testing.assert_array_equal(rays[jj, ii], pixels_to_normalised(lens, np.c_[ii, jj].astype(float)))
    assert offset._pixel_rays(cam).shape == (0, 0, 2)


def test_bench_stream_figures(frames):
    from ibs_force.cli import bench

    cam, img, depth_m = frames["sphere11"]
    ts = bench.stream_latencies([(img, depth_m)], cam, TH, 6)
    keys = bench._latency_keys("depth", ts)
    assert keys["stream_depth_p50_ms"] <= keys["stream_depth_p99_ms"] <= keys["stream_depth_worst_ms"]
    assert keys["stream_depth_worst_ms"] == pytest.approx(float(ts.max()))
    peak, kept = bench.frame_allocation([(img, depth_m)], cam, TH, warm=2)
    assert peak > 0 and kept <= peak
    with pytest.raises(RuntimeError, match="bench frame 0"):
        bench.stream_latencies([(img, depth_m[:-1])], cam, TH, 1)
    rows = {r[0] for r in bench.ROWS + bench.SWEEP_ROWS}
    for key, (num, den) in bench.RATIOS.items():  # every ratio and its figures in the table
        assert {key, num, den} <= rows, key


# --- the CLI: a stream of images with a folder of depth images -------------------------------
def _stream_files(tmp_path, frames, names, depth_names):
    from ibs_force.estimator.camera import save_camera
    from ibs_force.outputs import write_png

    cam, img, depth_m = frames["sphere11"]
    (tmp_path / "img").mkdir()
    (tmp_path / "depth").mkdir()
    for n in names:
        write_png(tmp_path / "img" / f"{n}.png", img)
    for n, d in depth_names.items():
        np.save(tmp_path / "depth" / f"{n}.npy", d)
    save_camera(cam, tmp_path / "cam.json")
    return cam, img, depth_m


def test_cli_stream_with_a_depth_folder_matched_by_name(frames, tmp_path, cli):
    import json

    cam, img, depth_m = frames["sphere11"]
    _stream_files(tmp_path, frames, ["f0", "f1", "f2", "f3"], {"f0": depth_m, "f1": depth_m[:-2], "f2": depth_m})
    code, out, err = cli(
        "estimate", str(tmp_path / "img"), "--depth", str(tmp_path / "depth"), "--camera", str(tmp_path / "cam.json")
    )
    recs = [json.loads(line) for line in out.splitlines()]
    assert [r["frame"] for r in recs] == [0, 1, 2, 3]
    ref = estimate(img, cam, thruster=TH, depth=depth_m)
    for r in (recs[0], recs[2]):
        assert r["error"] is None
        np.testing.assert_allclose(r["force_N"], ref.force_N, rtol=1e-12)
        assert "range_only" not in r["flags"]
    assert "depth image" in recs[1]["error"] and "f1.npy" in recs[1]["error"]
    assert "no depth image" in recs[3]["error"] and "f3" in recs[3]["error"]
    assert code != 0 and "2 of 4 frames refused" in err


def test_cli_stream_with_a_depth_folder_matched_by_order(frames, tmp_path, cli):
    import json

    cam, img, depth_m = frames["sphere11"]
    _stream_files(tmp_path, frames, ["a", "b"], {"d0": depth_m, "d1": depth_m})
    code, out, _ = cli(
        "estimate",
        str(tmp_path / "img"),
        "--depth",
        str(tmp_path / "depth"),
        "--camera",
        str(tmp_path / "cam.json"),
        "--format",
        "jsonl",
    )
    recs = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and len(recs) == 2 and all(r["error"] is None for r in recs)
    code, _, err = cli(
        "estimate",
        str(tmp_path / "img" / "a.png"),
        "--depth",
        str(tmp_path / "depth"),
        "--camera",
        str(tmp_path / "cam.json"),
    )
    assert code != 0 and "folder" in err
