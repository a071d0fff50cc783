"""Bodies built of boxes (a bus, panels, booms), each of its own mass: the mesh and the
inertia tensor about their common CoM.

A part is a solid box of uniform density: its inertia about its centre is
m/12 diag(b^2 + c^2, a^2 + c^2, a^2 + b^2) in its own axes, turned into the body's and
moved to the body's CoM by the parallel-axis theorem, m (|d|^2 I - d d^T). Frame M has its
origin at that CoM and the axes the parts are given in. The parts may overlap (a boom's
end inside the bus): each is a closed box with outward faces, so no face is ever reached
from inside another part first (``Target.outward``), and the inertia counts each part's
own mass once.

``envisat`` is the worked example's body: Envisat's layout (a bus, a solar array on a
yoke off one end, the radar antenna along one side) at a chosen scale; ``random_body``
draws a body of a bus and zero to three panels and booms for the held-back scenes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Envisat's layout at full size, approximately (name, extents m, centre m, roll degrees,
#: mass kg): the bus (10 x 4.5 x 4 m), the solar array (14 x 5 m, turned 30 degrees about
#: x) on a yoke off the bus's +x end (each overlapping its neighbours by 0.1-0.2 m), and
#: ASAR, the 10 x 1.3 m radar antenna, along the bus's -z face; 8.2 t in all
ENVISAT_PARTS_M = (
    ("bus", (10.0, 4.5, 4.0), (0.0, 0.0, 0.0), 0.0, 7000.0),
    ("array", (14.0, 5.0, 0.1), (13.5, 0.0, 0.0), 30.0, 350.0),
    ("yoke", (1.8, 0.6, 0.6), (5.7, 0.0, 0.0), 0.0, 50.0),
    ("asar", (10.0, 1.3, 0.3), (0.0, 0.0, -2.14), 0.0, 800.0),
)


@dataclass(frozen=True)
class Part:
    """A solid box: ``extents_m`` (3,) along its own axes, its centre ``centre_m`` (3,) in
    the body's frame, turned ``roll_deg`` about the body's x axis, of ``mass_kg``."""

    extents_m: tuple
    centre_m: tuple
    mass_kg: float
    roll_deg: float = 0.0

    @property
    def R(self) -> np.ndarray:
        """The part's axes in the body's frame (3, 3): a turn about x."""
        a = np.radians(self.roll_deg)
        return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])

    def inertia_about_centre(self) -> np.ndarray:
        """(3, 3) kg m^2, the body's axes, about the part's centre."""
        a, b, c = np.asarray(self.extents_m, float) ** 2
        own = self.mass_kg / 12.0 * np.diag([b + c, a + c, a + b])
        return self.R @ own @ self.R.T


@dataclass(frozen=True)
class Body:
    """A body of parts: ``target`` (render.targets.Target, frame M: origin at the CoM),
    ``I_M`` (3, 3) kg m^2 about the CoM, ``mass_kg`` and ``radius_m``, the farthest
    vertex from the CoM."""

    target: object
    I_M: np.ndarray
    mass_kg: float
    radius_m: float


def inertia_of_parts(parts) -> tuple:
    """(CoM (3,) m in the parts' frame, inertia (3, 3) kg m^2 about it, total mass kg)."""
    m = np.array([p.mass_kg for p in parts], float)
    if np.any(m <= 0):
        raise ValueError("every part needs a positive mass")
    c = np.array([p.centre_m for p in parts], float)
    com = (m[:, None] * c).sum(axis=0) / m.sum()
    I = np.zeros((3, 3))
    for p, mk, ck in zip(parts, m, c):
        d = ck - com
        I += p.inertia_about_centre() + mk * (d @ d * np.eye(3) - np.outer(d, d))
    return com, I, float(m.sum())


def build_body(parts, name: str = "body", cell_m: float | None = None) -> Body:
    """The ``Body`` of ``parts`` (sequence of ``Part``): each box's faces subdivided to
    edges of at most ``cell_m`` metres (method 1's quadrature is per face; default a
    twentieth of the largest part's longest edge)."""
    import trimesh

    from ibs_force.render.targets import Target

    com, I_M, mass = inertia_of_parts(parts)
    cell = cell_m or max(max(p.extents_m) for p in parts) / 20.0
    V, F, off = [], [], 0
    for p in parts:
        box = trimesh.creation.box(extents=p.extents_m)
        v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=cell)
        V.append(np.asarray(v, float) @ p.R.T + np.asarray(p.centre_m, float) - com)
        F.append(np.asarray(f, np.int64) + off)
        off += len(v)
    V_M, faces = np.vstack(V), np.vstack(F)
    target = Target(name, V_M, faces, convex=len(parts) == 1, outward=True)
    return Body(target, I_M, mass, float(np.linalg.norm(V_M, axis=1).max()))


def envisat(scale: float = 1.0, cell_m: float | None = None) -> Body:
    """Envisat's layout (``ENVISAT_PARTS_M``) at ``scale`` (lengths times ``scale``; the
    masses times scale^3, a body of the same densities)."""
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    parts = [
        Part(tuple(scale * np.asarray(e)), tuple(scale * np.asarray(c)), m * scale**3, roll)
        for _, e, c, roll, m in ENVISAT_PARTS_M
    ]
    return build_body(parts, "envisat", cell_m)


def random_body(rng: np.random.Generator, size_m: float) -> Body:
    """A bus (a box of edges between 0.3 and 1 of ``size_m``, metres) and zero to three
    attachments: panels (thin plates off a face, turned about x at random) or booms
    (thin rods along an axis), of densities drawn per part."""
    ext = size_m * rng.uniform(0.3, 1.0, 3)
    parts = [Part(tuple(ext), (0.0, 0.0, 0.0), float(np.prod(ext) * rng.uniform(200, 800)))]
    for _ in range(int(rng.integers(0, 4))):
        side = float(rng.choice([-1.0, 1.0]))
        axis = int(rng.integers(0, 3))
        if rng.uniform() < 0.6:  # a panel, off the bus along its x axis (a roll turns its plane)
            e = (size_m * rng.uniform(0.4, 1.2), size_m * rng.uniform(0.2, 0.6), size_m * rng.uniform(0.01, 0.04))
            c = np.zeros(3)
            c[0] = side * (ext[0] / 2 + e[0] / 2 + size_m * rng.uniform(0.0, 0.1))
            roll = float(rng.uniform(-90, 90))
        else:  # a boom along one of the bus's axes, out of one face
            e = np.full(3, size_m * rng.uniform(0.03, 0.08))
            e[axis] = size_m * rng.uniform(0.3, 1.0)
            c = np.zeros(3)
            c[axis] = side * (ext[axis] / 2 + e[axis] / 2 - 0.01 * size_m)  # its root inside the bus
            e, roll = tuple(e), 0.0
        parts.append(Part(tuple(e), tuple(c), float(np.prod(e) * rng.uniform(100, 2700)), roll))
    return build_body(parts, "random", size_m / 15.0)
