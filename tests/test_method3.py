"""Method 3 (exact boundary integral and the study's grid) against the reference values and against
independent closed forms."""

import numpy as np
import pytest
from conftest import rel_err
from scipy.integrate import quad
from scipy.special import erf

from ibs_force.estimator.frames import Rz, project_from_apex
from ibs_force.estimator.method3 import force_exact, force_grid, gaussian_moments, orient, winding_inside
from ibs_force.study import get_case, study_silhouette_f
from ibs_force.tolerances import FORCE_REL_CONVERGED, REF_PRINT_REL, STUDY_SPREAD_FZ

# physics notes §5, converged reference values (N), cut at alpha0 / no cut
REF_VALUES = {
    ("cylinder", 3): ([0, 5.32966e-4, 1.76376e-2], [0, 5.99954e-4, 1.82815e-2]),
    ("cylinder", 9): ([1.31182e-4, 1.35206e-4, 2.74679e-2], [1.61306e-4, 1.97350e-4, 2.82842e-2]),
    ("sphere", 10): ([2.56465e-4, 0, 3.32738e-3], [3.11364e-4, 0, 3.77562e-3]),
}


def circle(r, n=20000, centre=(0.0, 0.0)):
    t = 2 * np.pi * np.arange(n) / n
    return np.c_[centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)]


@pytest.mark.parametrize("key", list(REF_VALUES))
@pytest.mark.parametrize("cut", [True, False])
def test_exact_method3_reproduces_spec_reference(th, key, cut):
    ref = REF_VALUES[key][0 if cut else 1]
    sil = study_silhouette_f(get_case(*key), th.f)
    # the values are printed to 6 digits: their rounding is below REF_PRINT_REL of |F|
    assert rel_err(force_exact(th, [sil], cut=cut), ref) < REF_PRINT_REL


def test_total_thrust_of_spec(th):
    big = circle(50 * th.f * th.tan_a0)  # swallows the whole beam
    assert force_exact(th, [big], cut=False)[2] == pytest.approx(3.1305e-2, rel=2e-5)
    assert force_exact(th, [big], cut=True)[2] == pytest.approx(2.97462e-2, rel=2e-6)
    assert th.total_thrust() == pytest.approx(3.1305e-2, rel=2e-5)


def test_rectangle_against_erf_products(th):
    """No cut: the Gaussian integral over a rectangle factorises in x and y."""
    a = th.C / 2
    x0, x1, y0, y1 = -0.4, 1.3, 0.2, 0.9
    rect_xi = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    s = np.sqrt(np.pi / a) / 2
    Ex, Ey = s * (erf(np.sqrt(a) * x1) - erf(np.sqrt(a) * x0)), s * (erf(np.sqrt(a) * y1) - erf(np.sqrt(a) * y0))
    Mx = (np.exp(-a * x0**2) - np.exp(-a * x1**2)) / (2 * a) * Ey
    My = (np.exp(-a * y0**2) - np.exp(-a * y1**2)) / (2 * a) * Ex
    got = gaussian_moments([rect_xi], a, cut=False)
    np.testing.assert_allclose(got, [Mx, My, Ex * Ey], rtol=1e-12)


def test_rectangle_with_cut_against_adaptive_quadrature(th):
    """Cut: integrate over the rectangle within the unit disc by scipy's adaptive quad."""
    a = th.C / 2
    x0, x1, y0, y1 = 0.3, 1.4, -0.2, 0.9
    rect = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def inner(x, k):
        top = min(y1, np.sqrt(max(0.0, 1 - x * x)))
        bot = max(y0, -np.sqrt(max(0.0, 1 - x * x)))
        if top <= bot:
            return 0.0
        fy = [
            lambda y: x * np.exp(-a * (x * x + y * y)),
            lambda y: y * np.exp(-a * (x * x + y * y)),
            lambda y: np.exp(-a * (x * x + y * y)),
        ][k]
        return quad(fy, bot, top, epsabs=1e-14, epsrel=1e-13)[0]

    ref = [quad(inner, x0, 1.0, args=(k,), epsabs=1e-14, epsrel=1e-13, limit=200)[0] for k in range(3)]
    np.testing.assert_allclose(gaussian_moments([rect], a, cut=True), ref, rtol=1e-9)


def test_hole_and_several_blobs(th):
    """An annulus (hole kept as a clockwise contour) and two disjoint blobs add up."""
    a = th.C / 2
    r1, r2, n = 0.3, 0.8, 40000
    # area-preserving polygons: the integrand is radial, so scale radii to the circle's area
    k = np.sqrt(2 * np.pi / (n * np.sin(2 * np.pi / n)))
    ring = [orient(circle(r2 * k, n)), orient(circle(r1 * k, n), hole=True)]
    ref = np.pi * (np.exp(-a * r1**2) - np.exp(-a * r2**2)) / a
    assert gaussian_moments(ring, a, cut=True)[2] == pytest.approx(ref, rel=1e-8)
    sq1 = np.array([[0.1, 0.1], [0.5, 0.1], [0.5, 0.6], [0.1, 0.6]])
    sq2 = sq1 - [0.9, 0.8]
    both = gaussian_moments([sq1, sq2], a, cut=True)
    np.testing.assert_allclose(both, gaussian_moments([sq1], a, True) + gaussian_moments([sq2], a, True), rtol=1e-13)
    # a clockwise contour on its own is a hole: negative contribution
    np.testing.assert_allclose(gaussian_moments([sq1[::-1]], a, True), -gaussian_moments([sq1], a, True), rtol=1e-13)


def test_edge_through_the_origin_and_on_the_cut_circle(th):
    """Degenerate pieces: an edge through the apex's axis, vertices on the unit circle."""
    a = th.C / 2
    tri = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 0.7]])  # base through the origin
    sym = gaussian_moments([tri], a, cut=True)
    assert abs(sym[0]) < 1e-15
    sq = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # inscribed in the circle
    big = np.array([[1.5, 0.0], [0.0, 1.5], [-1.5, 0.0], [0.0, -1.5]])
    assert gaussian_moments([sq], a, cut=True)[2] == pytest.approx(gaussian_moments([sq], a, cut=False)[2], rel=1e-13)
    disc = np.pi * (1 - np.exp(-a)) / a
    # the big square (edges 1.06 from the origin) holds the whole disc: the cut leaves the disc
    assert gaussian_moments([big], a, True)[2] == pytest.approx(disc, rel=1e-13)
    assert gaussian_moments([sq], a, True)[2] < disc


@pytest.mark.parametrize("key", [("cylinder", 9), ("sphere", 10)])
def test_rotation_about_beam_axis(th, key):
    """Rotating the silhouette about z_T by g rotates the force by g."""
    sil = study_silhouette_f(get_case(*key), th.f)
    F = force_exact(th, [sil])
    for g in (0.3, 1.9, -2.5):
        R = Rz(g)
        np.testing.assert_allclose(force_exact(th, [sil @ R[:2, :2].T]), R @ F, atol=1e-12 * np.linalg.norm(F))


@pytest.mark.parametrize("case", [1, 2, 3])
def test_symmetric_geometry_has_no_side_force(th, case):
    F = force_exact(th, [study_silhouette_f(get_case("cylinder", case), th.f)])
    assert abs(F[0]) < 1e-12 * np.linalg.norm(F)  # mirror symmetry in x_T
    Fs = force_exact(th, [study_silhouette_f(get_case("sphere", case), th.f)])
    assert np.abs(Fs[:2]).max() < 1e-12 * np.linalg.norm(Fs)  # on the axis


@pytest.mark.parametrize("case,study_fz", [(3, 1.766e-2), (9, 2.745e-2)])
def test_grid_method3_reproduces_the_study_at_I20(th, case, study_fz):
    F = force_grid(th, [study_silhouette_f(get_case("cylinder", case), th.f)], rings=20)
    assert abs(F[2] - study_fz) / study_fz < STUDY_SPREAD_FZ


@pytest.mark.slow
def test_grid_method3_converges_to_exact(th):
    sil = study_silhouette_f(get_case("sphere", 11), th.f)
    ref = force_exact(th, [sil])
    errs = [rel_err(force_grid(th, [sil], I), ref) for I in (10, 40, 160, 640)]
    assert errs[-1] < FORCE_REL_CONVERGED
    assert errs[-1] < errs[0] / 20  # error falls with I (slowly: the study's Table 7)


def test_grid_without_cut_extends_beyond_alpha0(th):
    big = circle(50 * th.f * th.tan_a0, 4000)
    assert force_grid(th, [big], 40, cut=False)[2] == pytest.approx(th.total_thrust(), rel=2e-3)
    assert force_grid(th, [big], 40, cut=True)[2] == pytest.approx(th.total_thrust(cut=True), rel=2e-3)


def test_projection_refuses_points_behind_apex(th):
    with pytest.raises(ValueError, match="behind"):
        project_from_apex(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), th.f)


def test_winding_inside_counts_holes_overlaps_and_edges():
    """The grid's point-in-polygon test: an annulus (its hole clockwise) holds the points
    between its radii; two overlapping counter-clockwise squares hold their union; a
    clockwise square alone holds nothing; on a square's edges the ray's rule decides as
    matplotlib's does (the bottom edge out, the others in); NaN and inf points lie in none."""
    rng = np.random.default_rng(5)
    p = rng.uniform(-1.2, 1.2, (4000, 2))
    r = np.hypot(p[:, 0], p[:, 1])
    ring = [orient(circle(1.0, 4096)), orient(circle(0.4, 4096), hole=True)]
    inside = winding_inside(p, ring)
    clear = (np.abs(r - 1.0) > 1e-3) & (np.abs(r - 0.4) > 1e-3)  # the polygons' chords off the circles
    np.testing.assert_array_equal(inside[clear], ((r > 0.4) & (r < 1.0))[clear])
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    union = winding_inside(p, [sq, sq + 0.5])
    in_sq = lambda q: np.all((q >= 0) & (q < 1), axis=1)  # noqa: E731
    np.testing.assert_array_equal(union, in_sq(p) | in_sq(p - 0.5))
    assert not winding_inside(p, [sq[::-1]]).any()
    on_edges = np.array([[0.0, 0.5], [0.5, 0.0], [1.0, 0.5], [0.5, 1.0], [0.5, 0.5]])
    np.testing.assert_array_equal(winding_inside(on_edges, [sq]), [True, False, True, True, True])
    bad = np.array([[np.nan, 0.5], [0.5, np.inf], [0.5, 0.5]])
    np.testing.assert_array_equal(winding_inside(bad, [sq]), [False, False, True])


def test_the_study_grid_needs_no_matplotlib():
    """The onboard core's method 3, grid included, runs without matplotlib imported."""
    import subprocess
    import sys

    code = (
        "import sys; from ibs_force.estimator.method3 import force_grid; from ibs_force.estimator.thruster import "
        "Thruster; import numpy as np; t = 2 * np.pi * np.arange(64) / 64; "
        "F = force_grid(Thruster(), [0.02 * np.c_[np.cos(t), np.sin(t)]]); "
        "print(F[2] > 0, 'matplotlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False"]
