"""Method 1 (mesh truth) and method 2 (spherical cap) against method 3 and the reference values;
self-shadowing, mesh files, the self-similar beam."""

import numpy as np
import pytest
import trimesh
from conftest import rel_err
from test_method3 import REF_VALUES

from ibs_force.estimator.frames import Rz
from ibs_force.estimator.method2 import force_sphere_cap
from ibs_force.estimator.method3 import force_exact, torque_from_force
from ibs_force.estimator.thruster import h_profile
from ibs_force.render.targets import Target, combine, load_target, mesh_silhouette_f, method1, study_target
from ibs_force.study import CASES, SPHERE, Pose, get_case, rel_error, study_silhouette_f
from ibs_force.tolerances import FORCE_REL_CONVERGED, FORCE_REL_METHOD2


@pytest.mark.parametrize("key", list(REF_VALUES))
@pytest.mark.parametrize("cut", [True, False])
def test_method1_reproduces_spec_reference(th, key, cut):
    c = get_case(*key)
    F = method1(th, study_target(c.target), c.pose, cut=cut).force_N
    assert rel_err(F, REF_VALUES[key][0 if cut else 1]) < FORCE_REL_CONVERGED


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.target}{c.case}")
def test_all_27_cases_method1_and_exact_method3_agree(th, case):
    """Two independent integrals: over the mesh's faces in 3-D and along the analytic
    silhouette. Both are within 1e-4 of |F| of the converged value, so of each other."""
    ref = force_exact(th, [study_silhouette_f(case, th.f)])
    r1 = method1(th, study_target(case.target), case.pose)
    assert rel_error(r1.force_N, ref, th) < FORCE_REL_CONVERGED
    # torque: method 1 integrates (p - B) x dF over the faces, method 3 uses -B x F
    T3 = torque_from_force(case.pose.com_T, ref)
    scale = max(np.linalg.norm(T3), 1e-6 * th.total_thrust() * np.linalg.norm(case.pose.com_T))
    assert np.abs(r1.torque_Nm - T3).max() / scale < FORCE_REL_CONVERGED


@pytest.mark.parametrize("case", [c for c in CASES if c.target == "sphere"], ids=lambda c: f"sphere{c.case}")
def test_method2_agrees_with_method1_without_cut(th, case):
    centre = case.pose.to_T(np.array([SPHERE.centre_M]))[0]
    F2 = force_sphere_cap(th, centre, SPHERE.radius)
    F1 = method1(th, study_target("sphere"), case.pose, cut=False).force_N
    assert rel_err(F2, F1) < FORCE_REL_METHOD2


def test_method1_rotation_about_beam_axis(th):
    """Target and beam rotated together about z_T: the force rotates with them."""
    c = get_case("cylinder", 9)
    tgt = study_target("cylinder", 256)
    F = method1(th, tgt, c.pose).force_N
    g = 1.1
    R = Rz(g)
    pose = Pose(tuple(R @ np.asarray(c.pose.com_T)), c.pose.angles_deg)
    # rotate the mesh in M so that R_T_from_M' = R @ R_T_from_M
    V_rot = (np.linalg.inv(pose.R_T_from_M) @ R @ c.pose.R_T_from_M @ tgt.V_M.T).T
    F_rot = method1(th, Target("rot", V_rot, tgt.faces, True), pose).force_N
    np.testing.assert_allclose(F_rot, R @ F, atol=1e-10 * np.linalg.norm(F))


def _box(size, centre):
    b = trimesh.creation.box(size)
    b.apply_translation(centre)
    return Target("box", b.vertices, b.faces, True)


def test_self_shadowing_panel_in_front_of_box(th):
    """A panel in front of a box takes the ions that would have hit the box behind it.

    Independent check: under the conical beam the total force is exact method 3 on the
    union of the projected faces (shapely)."""
    box = _box([1.0, 1.0, 1.0], [0, 0, 0])
    panel = _box([0.5, 0.5, 0.02], [-0.1, 0.1, -0.8])
    both = combine(box, panel)
    pose = Pose((0.1, 0.1, 6.0))
    F_both = method1(th, both, pose).force_N
    F_union = force_exact(th, mesh_silhouette_f(th, both, pose))
    assert rel_err(F_both, F_union) < FORCE_REL_CONVERGED
    F_sum = method1(th, box, pose).force_N + method1(th, panel, pose).force_N
    assert rel_err(F_sum, F_union) > 0.05  # counting the shadowed faces too is far off


@pytest.mark.slow
def test_beam_through_a_hole(th, tmp_path):
    """A ring (annulus) lets the beam's core pass: a mesh file with a hole, loaded from STL."""
    ring = trimesh.creation.annulus(r_min=0.3, r_max=1.0, height=0.5, sections=512)
    path = tmp_path / "ring.stl"
    ring.export(path)
    tgt = load_target(path)
    assert not tgt.convex
    pose = Pose((0.05, -0.02, 6.0), (8.0, 0.0, 0.0))
    sil = mesh_silhouette_f(th, tgt, pose)
    assert len(sil) == 2  # outline and hole
    F1 = method1(th, tgt, pose).force_N
    assert rel_err(F1, force_exact(th, sil)) < FORCE_REL_CONVERGED
    solid = trimesh.creation.cylinder(radius=1.0, height=0.5, sections=512)
    solid.export(tmp_path / "disc.obj")
    F_solid = method1(th, load_target(tmp_path / "disc.obj"), pose).force_N
    assert F1[2] < 0.8 * F_solid[2]  # the hole lets a good part of the beam through


def test_mesh_file_formats_load_the_same(th, tmp_path):
    tgt = study_target("cylinder", 128)
    tm = trimesh.Trimesh(tgt.V_M, tgt.faces)
    pose = get_case("cylinder", 9).pose
    F = method1(th, tgt, pose).force_N
    for ext in ("stl", "obj", "glb", "ply"):
        p = tmp_path / f"cyl.{ext}"
        tm.export(p)
        F_file = method1(th, load_target(p, com_M=(0, 0, 0)), pose).force_N
        assert rel_err(F_file, F) < 1e-6, ext


def test_bad_mesh_file(tmp_path):
    bad = tmp_path / "bad.stl"
    bad.write_text("not a mesh")
    with pytest.raises(ValueError, match="cannot load"):
        load_target(bad)
    with pytest.raises(ValueError, match="not found"):
        load_target(tmp_path / "missing.obj")


def test_target_behind_apex(th):
    with pytest.raises(ValueError, match="behind"):
        method1(th, study_target("cylinder", 64), Pose((0.0, 0.0, 1.0)))


def test_selfsimilar_beam_tends_to_conical(th):
    """Te -> 0: M0 -> infinity and the self-similar beam is the conical one."""
    z = np.array([1.0, 3.0, 7.0, 20.0])
    cold = th.with_(model="selfsimilar", Te_eV=1e-6)
    h_c, dh_c = h_profile(th, z)
    h_s, dh_s = h_profile(cold, z)
    np.testing.assert_allclose(h_s, h_c, rtol=1e-6)
    c = get_case("cylinder", 9)
    tgt = study_target("cylinder", 256)
    F_con = method1(th, tgt, c.pose).force_N
    assert rel_err(method1(cold, tgt, c.pose).force_N, F_con) < 1e-5
    # at Te = 3 eV the beam spreads more: h' grows with z, less of the beam hits the target
    hot = th.with_(model="selfsimilar", Te_eV=3.0)
    h_h, dh_h = h_profile(hot, z)
    assert np.all(dh_h > th.tan_a0) and np.all(np.diff(dh_h) > 0) and np.all(h_h > h_c)
    # cylinder case 1 swallows the whole cut cone of the conical beam; the wider hot beam
    # loses more than 1 % of it (far above the quadrature's 1e-5)
    pose1 = get_case("cylinder", 1).pose
    assert method1(hot, tgt, pose1).force_N[2] < 0.99 * method1(th, tgt, pose1).force_N[2]


def test_selfsimilar_h_solves_its_ode(th):
    hot = th.with_(model="selfsimilar", Te_eV=3.0)
    z = np.linspace(1.0, 10.0, 50)
    h, dh = h_profile(hot, z)
    k = 2 * hot.C / hot.M0**2
    np.testing.assert_allclose(dh, np.sqrt(hot.tan_a0**2 + k * np.log(h)), rtol=1e-9)
    eps = 1e-4
    fd = (h_profile(hot, z + eps)[0] - h_profile(hot, z - eps)[0]) / (2 * eps) * hot.R0
    np.testing.assert_allclose(fd, dh, rtol=1e-6)
    assert h_profile(hot, np.array([hot.zN]))[0][0] == pytest.approx(1.0, abs=1e-12)


def test_method1_takes_the_first_surface_whatever_the_winding(th):
    """A box with a third of its faces wound the wrong way: through the rays (a mesh not
    known to be convex) its force is the consistent box's to 1e-9; taken as convex, with
    its normals believed, it would be far off (the faces that point away are dropped)."""
    import trimesh

    from ibs_force.render.targets import Target, method1
    from ibs_force.study import Pose

    b = trimesh.creation.box((1.0, 0.8, 0.6))
    flipped = b.faces.copy()
    flipped[::3] = flipped[::3, ::-1]
    pose = Pose((0.2, 0.1, 6.0), (20.0, 30.0, 10.0))
    ref = method1(th, Target("box", b.vertices, b.faces, convex=True), pose).force_N
    F = method1(th, Target("flipped", b.vertices, flipped, convex=False), pose).force_N
    assert np.max(np.abs(F - ref)) < 1e-9 * np.linalg.norm(ref)  # the same faces, another path
    believed = method1(th, Target("flipped", b.vertices, flipped, convex=True), pose).force_N
    assert np.max(np.abs(believed - ref)) > 1e-2 * np.linalg.norm(ref)


def test_convex_silhouette_is_the_union_of_the_faces(th):
    """truth's silhouette of a convex target (the hull of its projected vertices) against
    the union of its projected faces (the general path): the same force to 1e-9."""
    import dataclasses

    from ibs_force.estimator.method3 import force_exact
    from ibs_force.render.targets import mesh_silhouette_f, study_target
    from ibs_force.study import get_case

    tgt = study_target("cylinder", 64)
    pose = get_case("cylinder", 9).pose
    hull = force_exact(th, mesh_silhouette_f(th, tgt, pose))
    union = force_exact(th, mesh_silhouette_f(th, dataclasses.replace(tgt, convex=False, _tm=None), pose))
    assert np.max(np.abs(hull - union)) < 1e-9 * np.linalg.norm(union)


def _scenes_for_the_union():
    """Meshes whose projections test every part of the union builder: a torus (a real
    hole) with a third of its faces flipped, a frame in front of a plate (the frame's
    hole covered: an enclosed region to fill), a box inside the torus's hole (an island
    in a real hole), an open, non-watertight torus (faces missing)."""
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=80, minor_sections=40)
    F = np.asarray(torus.faces).copy()
    flip = np.random.default_rng(1).random(len(F)) < 0.33
    F[flip] = F[flip][:, ::-1]
    bars = [
        trimesh.creation.box((2.0, 0.5, 0.1), trimesh.transformations.translation_matrix((0, y, 0)))
        for y in (-0.75, 0.75)
    ] + [
        trimesh.creation.box((0.5, 1.0, 0.1), trimesh.transformations.translation_matrix((x, 0, 0)))
        for x in (-0.75, 0.75)
    ]
    plate = trimesh.creation.box((3.0, 3.0, 0.1), trimesh.transformations.translation_matrix((0, 0, 1.0)))
    framed = trimesh.util.concatenate(bars + [plate])
    island = trimesh.util.concatenate([torus, trimesh.creation.box((0.3, 0.3, 0.3))])
    open_torus = trimesh.Trimesh(torus.vertices, np.asarray(torus.faces)[::3], process=False)
    return {
        "torus, flipped faces": (torus.vertices, F),
        "frame before a plate": (framed.vertices, framed.faces),
        "box in the torus's hole": (island.vertices, island.faces),
        "open torus": (open_torus.vertices, open_torus.faces),
    }


@pytest.mark.parametrize("name", list(_scenes_for_the_union()))
def test_the_silhouette_builder_is_the_union_of_all_faces(name):
    """``projected_union`` (the faces at fold edges, their enclosed regions filled where
    other faces cover them) against shapely's union of every projected face, an
    independent computation: the same region to 1e-9 of its area."""
    import shapely

    from ibs_force.estimator.frames import project_from_apex
    from ibs_force.render.targets import fold_faces, projected_union

    V, F = _scenes_for_the_union()[name]
    pose = Pose((0.1, 0.2, 8.0), (10.0, 5.0, 0.0))
    xy = project_from_apex(pose.to_T(np.asarray(V, float)), 0.2)
    F = np.asarray(F)
    mine = projected_union(xy, F)
    ref = shapely.unary_union(shapely.polygons(xy[F]))
    assert mine.symmetric_difference(ref).area < 1e-9 * ref.area
    if name == "torus, flipped faces":  # a smooth closed surface: few faces are needed
        assert fold_faces(xy, F).mean() < 0.2


@pytest.mark.slow
def test_a_fine_torus_is_not_convex():
    """trimesh's own test calls a 1 M-face torus convex (its dihedral angles within its
    tolerance); the volume against the hull's does not, and a sphere, a cylinder and a
    box stay convex."""
    from ibs_force.render.targets import is_convex_closed

    fine = trimesh.creation.torus(1.0, 0.3, major_sections=1000, minor_sections=500)
    assert fine.is_convex and not is_convex_closed(fine)  # the first: what we work around
    for m in (trimesh.creation.icosphere(4), trimesh.creation.cylinder(1.0, 2.0, sections=64), trimesh.creation.box()):
        assert is_convex_closed(m)


@pytest.mark.parametrize(
    "name, k, coarse, fine",
    [
        ("cylinder", 9, (16, 32, 64), 512),
        ("cylinder", 3, (16, 32), 512),
        ("sphere", 11, (2, 3, 4), 7),
        ("sphere", 10, (2, 3, 4), 7),
    ],
)
def test_a_faceted_outline_states_how_far_it_may_be_from_the_curved_body(th, name, k, coarse, fine):
    """``facet_error_N`` against the truth of the curved body (a much finer mesh of it):
    at every coarser resolution the force's true distance from the fine mesh's lies within
    the stated bound, and the bound falls as the mesh is refined. A box's outline (sharp
    edges) states none."""
    from ibs_force.render.targets import facet_error_N

    pose = get_case(name, k).pose
    F_fine = force_exact(th, mesh_silhouette_f(th, study_target(name, fine), pose))
    bounds = []
    for res in coarse:
        tgt = study_target(name, res)
        sil = mesh_silhouette_f(th, tgt, pose)
        bound, turn = facet_error_N(th, tgt, pose, sil)
        assert np.all(np.abs(force_exact(th, sil) - F_fine) <= bound + 1e-12 * np.linalg.norm(F_fine)), res
        assert 0 < turn < 30
        bounds.append(float(np.max(bound)))
    assert bounds[-1] < 0.5 * bounds[0]  # refined, the bound falls
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    tgt = Target("box", box.vertices, box.faces, convex=True, outward=True)
    bpose = Pose((0.0, 0.3, 6.0), (30.0, 20.0, 0.0))
    assert np.all(facet_error_N(th, tgt, bpose, mesh_silhouette_f(th, tgt, bpose))[0] == 0)


def test_truth_warns_of_a_coarse_mesh(tmp_path, cli):
    """A 16-sided cylinder: one warning line with the bound; a box (sharp edges): none."""
    import json

    trimesh.creation.cylinder(0.5, 1.5, sections=16).export(tmp_path / "c16.stl")
    trimesh.creation.box((1.0, 1.0, 1.0)).export(tmp_path / "box.stl")
    pose = ["--com", "0,0.3,6", "--angles", "30,20,0"]
    code, _, err = cli("truth", "--target", tmp_path / "c16.stl", *pose)
    assert code == 0 and len(err.strip().splitlines()) == 1 and "faceted" in err and "finer mesh" in err
    code, out, err = cli("truth", "--target", tmp_path / "box.stl", *pose, "--json")
    assert code == 0 and "faceted" not in err and json.loads(out)["facet_err_N"] == 0


def test_the_small_faces_polar_rule_is_as_accurate_as_the_full_one(th):
    """A fine torus that the cut circle crosses, its hole and shadows in view: its many
    small faces on the circle take the 3 x 3-node polar rule; with the full 6 x 8-node
    rule on 3 pieces per interval the force agrees to 1e-8 of |F|, with at least 5 times
    fewer nodes (3.6 k faces here)."""
    from ibs_force.estimator.method1 import Quadrature

    tm = trimesh.creation.torus(1.0, 0.3, major_sections=60, minor_sections=30)
    tgt = Target("torus", np.asarray(tm.vertices), np.asarray(tm.faces), convex=False)
    pose = Pose((0.0, 0.5, 8.0), (40.0, 20.0, 0.0))
    q = Quadrature()
    full = Quadrature(small_n_theta=q.n_theta, small_n_r=q.n_r, small_n_split=q.n_split)
    fast, ref = method1(th, tgt, pose, quad=q), method1(th, tgt, pose, quad=full)
    assert rel_err(fast.force_N, ref.force_N) < 1e-8
    assert fast.n_nodes * 5 < ref.n_nodes
