"""A ring ("sphere") as a 3D frame of great-circle belts, solved with PyNiteFEA.

Geometry (in the ring's own frame, metres). Each ring turns about its joint axis ``a``; its
child (the next ring inwards, or the payload for the inner ring) is carried on the axis ``c``
(the child's joint axis, or the inner frame's y axis, "down" at home, for the payload); ``b`` =
``a x c`` completes the triad. The belts are great circles of the belt centre-line radius
``R = diameter/2 - belt_depth/2`` (the machine's diameter is the outer one):

- belt A in the (a, c) plane: carries the child's mounts at ``+-R c``;
- belt B in the (a, b) plane: A and B cross at the ring's own bearing mounts ``+-R a``;
- with ``belts = 3``, the equator in the (b, c) plane (the thesis' third belt, Fig. 3.19: one
  full circle, two half circles and four quarter circles).

Each great circle is cut into ``segments_per_belt`` straight 3D beam elements (a multiple of 4,
so the crossings ``+-R a``, ``+-R b``, ``+-R c`` are nodes shared by the belts). The elements'
local z axis is the belt's plane normal, so the local ``Mz`` is in-plane bending (stress over
the radial ``belt_depth``) and ``My`` out-of-plane bending (over ``belt_width``).

Why PyNiteFEA: a maintained, pip-installable 3D frame library (linear static, modal, sparse
solver) that we can drive from Python without a mesh generator or an external solver; the ring
problems here are frames. The box section's properties are closed-form (thin-walled, exact
rectangle formulas), so ``sectionproperties`` is not needed.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..machine import AXES, Machine, Structure

__all__ = [
    "RING_AXES",
    "BoxSection",
    "RingFrame",
    "build_model",
    "ring_frame",
    "ring_structure",
    "ring_frames",
]

#: Per ring: (joint axis a, child axis c) as unit vectors of its own frame
#: (docs/conventions.md: outer turns about x and carries the middle's y axis; middle about y
#: carrying the inner's z; inner about z carrying the payload, whose "down" at home is the
#: inner frame's +y).
RING_AXES: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "outer": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])),
    "middle": (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "inner": (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])),
}


@dataclass(frozen=True)
class BoxSection:
    """A rectangular hollow belt section, optionally with a covering sheet on both flat faces.

    ``width`` is the size normal to the belt plane, ``depth`` the radial size, ``wall`` the
    wall thickness and ``sheet`` the covering sheet on each flat face (all m). The sheets
    (``depth`` tall, on the faces parallel to the belt plane) act as thicker side walls.
    """

    width: float
    depth: float
    wall: float
    sheet: float = 0.0

    @classmethod
    def from_structure(cls, s: Structure) -> BoxSection:
        """The section of a machine ``[<sphere>.structure]`` table."""
        return cls(width=s.belt_width, depth=s.belt_depth, wall=s.belt_wall,
                   sheet=s.sheet_thickness)

    @property
    def area(self) -> float:
        """Cross-section area (m^2)."""
        b, h, t, s = self.width, self.depth, self.wall, self.sheet
        return b * h - (b - 2 * t) * (h - 2 * t) + 2 * s * h

    @property
    def half_width(self) -> float:
        """Distance of the outermost fibre from the neutral axis across the belt (m)."""
        return self.width / 2 + self.sheet

    @property
    def i_in_plane(self) -> float:
        """Second moment for bending in the belt plane (about the plane normal), m^4."""
        b, h, t, s = self.width, self.depth, self.wall, self.sheet
        return (b * h**3 - (b - 2 * t) * (h - 2 * t) ** 3) / 12 + 2 * s * h**3 / 12

    @property
    def i_out_of_plane(self) -> float:
        """Second moment for bending out of the belt plane (about the radial axis), m^4."""
        b, h, t, s = self.width, self.depth, self.wall, self.sheet
        box = (h * b**3 - (h - 2 * t) * (b - 2 * t) ** 3) / 12
        return box + 2 * (h * s**3 / 12 + h * s * (b / 2 + s / 2) ** 2)

    @property
    def torsion_constant(self) -> float:
        """Saint-Venant torsion constant (m^4), Bredt's thin-walled formula for a closed
        section: ``4 A_m^2 / sum(s_i / t_i)`` over the mid-line of the walls."""
        b, h, t, s = self.width, self.depth, self.wall, self.sheet
        bm, hm = b - t, h - t
        return 4 * (bm * hm) ** 2 / (2 * bm / t + 2 * hm / (t + s))

    @property
    def enclosed_area(self) -> float:
        """Area enclosed by the walls' mid-line (m^2), for Bredt's shear flow."""
        return (self.width - self.wall) * (self.depth - self.wall)

    def stresses(self, forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normal stress at the four corners and the von Mises stress (Pa).

        Parameters
        ----------
        forces : (..., 6) array
            Internal forces in the element's local axes ``[N, Vy, Vz, T, My, Mz]`` (N, N m);
            local y is radial, local z the belt's plane normal.

        Returns
        -------
        sigma : (..., 4) array
            Normal stress ``N/A + Mz y/Iz - My z/Iy`` at the corners (y, z) = (+-depth/2,
            +-half_width), Pa.
        von_mises : (..., 4) array
            ``sqrt(sigma^2 + 3 tau^2)`` with ``tau`` the torsional (Bredt) shear stress plus
            the mean shear of the transverse forces on the walls parallel to them: a
            conservative combination at each corner (Pa).
        """
        f = np.asarray(forces, dtype=float)
        n, vy, vz, tq, my, mz = (f[..., k] for k in range(6))
        ys = np.array([1, 1, -1, -1]) * self.depth / 2
        zs = np.array([1, -1, 1, -1]) * self.half_width
        sigma = (n[..., None] / self.area + mz[..., None] * ys / self.i_in_plane
                 - my[..., None] * zs / self.i_out_of_plane)
        tau_t = np.abs(tq) / (2 * self.enclosed_area * self.wall)
        web = 2 * self.depth * (self.wall + self.sheet)   # walls carrying the radial shear Vy
        flange = 2 * self.width * self.wall               # walls carrying the normal shear Vz
        tau = tau_t + np.abs(vy) / web + np.abs(vz) / flange
        return sigma, np.sqrt(sigma**2 + 3 * tau[..., None] ** 2)


@dataclass
class RingFrame:
    """The frame of one ring (nodes, elements, mounts) and its PyNite model.

    Attributes
    ----------
    name : str
        'outer', 'middle' or 'inner'.
    radius_m : float
        Belt centre-line radius (m).
    nodes : (n, 3) array
        Node coordinates in the ring's own frame (m).
    elements : (m, 2) int array
        Node indices of each straight beam element.
    belt_of_element : (m,) int array
        0 = belt A (carries the child), 1 = belt B, 2 = the equator.
    normals : (m, 3) array
        Plane normal of each element's belt (the element's local z).
    bearing_nodes, child_nodes, payload_nodes : tuple of int
        The ring's own bearing mounts (``+-R a``, fixed), its child's mounts (``+-R c``), and
        the three mounts of the thesis' load case (``+R c`` and ``+-R b``).
    section : BoxSection
    structure : Structure
    mass_kg : float
        The ring's mass (machine description), spread along the belts in proportion to length.
    """

    name: str
    radius_m: float
    nodes: np.ndarray
    elements: np.ndarray
    belt_of_element: np.ndarray
    normals: np.ndarray
    bearing_nodes: tuple[int, int]
    child_nodes: tuple[int, int]
    payload_nodes: tuple[int, int, int]
    section: BoxSection
    structure: Structure
    mass_kg: float
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    child_axis: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def element_lengths(self) -> np.ndarray:
        """Element lengths (m), shape (m,)."""
        p = self.nodes[self.elements]
        return np.linalg.norm(p[:, 1] - p[:, 0], axis=1)

    @property
    def node_masses(self) -> np.ndarray:
        """The ring's mass lumped at the nodes (half of each element's share at each end), kg."""
        lengths = self.element_lengths
        m_elem = self.mass_kg * lengths / lengths.sum()
        out = np.zeros(len(self.nodes))
        np.add.at(out, self.elements[:, 0], m_elem / 2)
        np.add.at(out, self.elements[:, 1], m_elem / 2)
        return out

    def belt_structural_mass_kg(self) -> float:
        """Mass of the belts' box sections alone (section area x length x density), kg."""
        return self.section.area * self.element_lengths.sum() * self.structure.density

    def fe_model(self):
        """A fresh :class:`Pynite.FEModel3D` of this frame (see :func:`build_model`): both
        bearing mounts fixed in all six DOFs (the thesis' boundary condition), and a material
        density equal to the ring's mass per belt volume, so self-weight and modal mass are the
        machine's ring mass (gears, plates and bolts included)."""
        s = self.structure
        rho = self.mass_kg / (self.section.area * self.element_lengths.sum())
        return build_model(self.nodes, self.elements, self.normals, self.section,
                           youngs_modulus=s.youngs_modulus, shear_modulus=s.shear_modulus,
                           density=rho, fixed_nodes=self.bearing_nodes)


def build_model(nodes: np.ndarray, elements: np.ndarray, normals: np.ndarray,
                section: BoxSection, *, youngs_modulus: float, shear_modulus: float,
                density: float, fixed_nodes=(), supports: dict | None = None):
    """A :class:`Pynite.FEModel3D` of straight beam elements: nodes ``N{i}``, members ``E{j}``.

    Parameters
    ----------
    nodes : (n, 3) array
        Node coordinates (m).
    elements : (m, 2) int array
        Node indices of each element.
    normals : (m, 3) array
        The direction each element's local z axis is set to (the belt's plane normal); local y
        is then radial, so ``Iz`` (in-plane) uses ``section.i_in_plane``.
    section : BoxSection
    youngs_modulus, shear_modulus : float
        Pa.
    density : float
        kg/m^3 (used for self-weight and modal mass).
    fixed_nodes : iterable of int
        Nodes fixed in all six DOFs.
    supports : dict, optional
        Node index -> six booleans (DX, DY, DZ, RX, RY, RZ restrained) for other supports.
    """
    with warnings.catch_warnings():
        # PyNite pulls in optional plotting dependencies at import time.
        warnings.simplefilter("ignore")
        from Pynite import FEModel3D

    model = FEModel3D()
    for i, (x, y, z) in enumerate(np.asarray(nodes, dtype=float)):
        model.add_node(f"N{i}", float(x), float(y), float(z))
    nu = youngs_modulus / (2 * shear_modulus) - 1
    model.add_material("belt", youngs_modulus, shear_modulus, nu, density)
    # PyNite: Iy about local y (radial) = out-of-plane bending, Iz about local z = in-plane.
    model.add_section("belt", section.area, section.i_out_of_plane, section.i_in_plane,
                      section.torsion_constant)
    for j, (i0, i1) in enumerate(elements):
        name = f"E{j}"
        model.add_member(name, f"N{i0}", f"N{i1}", "belt", "belt")
        member = model.members[name]
        dc = member.T()[0:3, 0:3]
        n = np.asarray(normals[j], dtype=float)
        # PyNite rotates its default (y0, z0) about local x: z(t) = z0 cos t - y0 sin t.
        member.rotation = math.degrees(math.atan2(-n @ dc[1], n @ dc[2]))
    for i in fixed_nodes:
        model.def_support(f"N{i}", True, True, True, True, True, True)
    for i, flags in (supports or {}).items():
        model.def_support(f"N{i}", *[bool(f) for f in flags])
    return model


def _circle(u: np.ndarray, v: np.ndarray, radius: float, n: int) -> np.ndarray:
    t = 2 * np.pi * np.arange(n) / n
    return radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)


def ring_structure(machine: Machine, axis: str) -> Structure:
    """The ``[<axis>.structure]`` table of ring ``axis`` of ``machine``.

    Raises
    ------
    MachineError
        The machine has no such table (it is optional in the machine description, but every
        structural analysis needs the belts' section and material).
    """
    from ...errors import MachineError

    st = machine.sphere(axis).structure
    if st is None:
        raise MachineError(f"machine {machine.name!r}: table '[{axis}.structure]' is missing; the "
                           "structural model needs the belts' section and material "
                           "(see docs/structure.md)")
    return st


def ring_frame(machine: Machine, axis: str, *, segments_per_belt: int = 48,
               belts: int | None = None) -> RingFrame:
    """The frame of ring ``axis`` of ``machine`` (which needs a ``[<axis>.structure]`` table).

    ``segments_per_belt`` (a multiple of 4) sets the mesh; ``belts`` overrides the machine's
    belt count (2 or 3), to show the effect of the third belt.
    """
    sphere = machine.sphere(axis)
    st = ring_structure(machine, axis)
    if segments_per_belt < 8 or segments_per_belt % 4:
        raise ValueError(f"segments_per_belt = {segments_per_belt}; expected a multiple of 4, >= 8")
    nb = st.belts if belts is None else belts
    if nb not in (2, 3):
        raise ValueError(f"belts = {nb}; expected 2 or 3")
    a, c = RING_AXES[axis]
    b = np.cross(a, c)
    radius = sphere.diameter / 2 - st.belt_depth / 2
    planes = [(a, c), (a, b), (b, c)][:nb]
    keyed: dict[tuple, int] = {}
    nodes: list[np.ndarray] = []

    def node(p: np.ndarray) -> int:
        key = tuple(np.round(p / radius, 9) + 0.0)
        if key not in keyed:
            keyed[key] = len(nodes)
            nodes.append(p)
        return keyed[key]

    elements, belt_of, normals = [], [], []
    for k, (u, v) in enumerate(planes):
        pts = _circle(u, v, radius, segments_per_belt)
        idx = [node(p) for p in pts]
        nrm = np.cross(u, v)
        for s in range(segments_per_belt):
            elements.append((idx[s], idx[(s + 1) % segments_per_belt]))
            belt_of.append(k)
            normals.append(nrm)
    return RingFrame(
        name=axis, radius_m=radius, nodes=np.array(nodes), elements=np.array(elements),
        belt_of_element=np.array(belt_of), normals=np.array(normals),
        bearing_nodes=(node(radius * a), node(-radius * a)),
        child_nodes=(node(radius * c), node(-radius * c)),
        payload_nodes=(node(radius * c), node(radius * b), node(-radius * b)),
        section=BoxSection.from_structure(st), structure=st, mass_kg=sphere.mass,
        axis=a, child_axis=c)


def ring_frames(machine: Machine, **kw) -> dict[str, RingFrame]:
    """:func:`ring_frame` of the three rings, joint order (outer, middle, inner)."""
    return {axis: ring_frame(machine, axis, **kw) for axis in AXES}
