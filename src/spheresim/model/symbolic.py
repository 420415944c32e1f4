"""Independent symbolic equations of motion of the three-ring spherical simulator.

This module derives the rigid-body dynamics of the gimbal with
:mod:`sympy.physics.mechanics` (Kane's method) and turns the result into
numpy functions.  It is meant as a *reference*: the project's fast,
hand-written Newton–Euler code is tested against it, so nothing here shares
code or hand-derived terms with that implementation.

Model and conventions
---------------------
* Frames ``B`` (base, fixed), ``O`` (outer ring), ``M`` (middle ring) and
  ``I`` (inner ring) are right-handed and share one origin, the fixed centre
  of the machine.
* Joint angles ``q = (theta, psi, phi)``: the outer ring turns about base
  ``x`` (= outer ``x``) by ``theta``, the middle ring about outer ``y``
  (= middle ``y``) by ``psi``, the inner ring about middle ``z``
  (= inner ``z``) by ``phi``.  Positive angles are right-hand rotations, so
  ``R_BI = Rx(theta) @ Ry(psi) @ Rz(phi)`` maps inner to base coordinates.
* Generalised speeds are the joint rates, ``u = qdot``.
* Each ring ``k`` is a rigid body whose mass centre is the common centre
  (the rings are balanced, so they carry no gravity load) with a constant
  symmetric inertia tensor ``J_k`` about the centre in its own frame.
* The payload is a separate rigid body fixed to the inner ring: mass ``m``,
  mass centre at ``r`` (inner-frame coordinates) and inertia ``J_p`` about
  its own mass centre (inner frame).  The parallel-axis contribution comes
  out of the mechanics, not from a hand formula.
* Gravity: base ``y`` points down, ``g_B = [0, +g, 0]``; the potential
  energy is ``V = -m g_B . p_B`` with ``p_B`` the payload centre in base
  coordinates (zero at the centre).
* Joint ``j`` carries the actuator torque ``tau_j`` minus viscous damping
  ``d_j * qdot_j``, acting between the ring and its parent (the base is
  fixed, so its reaction is irrelevant).

The equations are ``M(q) qddot = F(q, qdot, tau)`` with
``F = tau - C(q, qdot) qdot - G(q) - d * qdot``.

Examples
--------
>>> import numpy as np
>>> from spheresim.model.symbolic import forward_dynamics
>>> J = np.diag([1.0, 1.0, 1.0])
>>> qdd = forward_dynamics(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0]),
...                        J_O=J, J_M=J, J_I=J, J_p=0 * J, m=0.0,
...                        r=np.zeros(3), g=9.81, d=np.zeros(3))
>>> np.round(qdd, 12)
array([0.33333333, 0.        , 0.        ])
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import sympy as sm
import sympy.physics.mechanics as me

from spheresim.errors import InputError

__all__ = [
    "SymbolicModel",
    "NumericModel",
    "derive",
    "numeric",
    "forward_dynamics",
    "INERTIA_ENTRY_ORDER",
]

#: Order of the six independent entries of a symmetric inertia tensor, as
#: (row, column) index pairs; this is the order of ``SymbolicModel.J_*_entries``.
INERTIA_ENTRY_ORDER: tuple[tuple[int, int], ...] = (
    (0, 0),
    (1, 1),
    (2, 2),
    (0, 1),
    (1, 2),
    (0, 2),
)


@dataclass(frozen=True, eq=False)
class SymbolicModel:
    """Symbolic equations of motion ``M(q) qddot = F(q, u, tau)``.

    All expressions use the plain symbols stored here (no functions of time),
    so they can be substituted, differentiated or lambdified directly.

    Attributes
    ----------
    q : tuple of sympy.Symbol
        Joint angles ``(theta, psi, phi)`` (outer, middle, inner), rad.
    u : tuple of sympy.Symbol
        Joint rates ``(theta_dot, psi_dot, phi_dot)`` = ``qdot``, rad/s.
    tau : tuple of sympy.Symbol
        Joint torques ``(tau_outer, tau_middle, tau_inner)``, N·m.
    d : tuple of sympy.Symbol
        Viscous damping constants of the three joints, N·m·s/rad.
    J_O, J_M, J_I, J_p : sympy.ImmutableMatrix
        Symmetric 3x3 inertia tensors (kg·m²) built from symbols: outer ring
        in ``O``, middle ring in ``M``, inner ring in ``I`` (all about the
        centre), payload in ``I`` about its own mass centre.
    J_O_entries, J_M_entries, J_I_entries, J_p_entries : tuple of sympy.Symbol
        The six independent entries of each tensor in
        :data:`INERTIA_ENTRY_ORDER` (xx, yy, zz, xy, yz, xz).
    m : sympy.Symbol
        Payload mass, kg.
    r : tuple of sympy.Symbol
        Payload mass-centre offset ``(r_x, r_y, r_z)`` in inner-frame
        coordinates, m.
    g : sympy.Symbol
        Gravitational acceleration (along base ``+y``), m/s².
    mass_matrix : sympy.ImmutableMatrix
        ``M(q)``, 3x3, symmetric positive definite for physical inertias.
    forcing : sympy.ImmutableMatrix
        ``F(q, u, tau)``, 3x1, ``= tau - C(q, u) u - G(q) - d * u``.
    kinetic_energy : sympy.Expr
        Total kinetic energy ``T(q, u)`` of the three rings and the payload.
    potential_energy : sympy.Expr
        Gravitational potential energy ``V(q)`` of the payload.
    kane : sympy.physics.mechanics.KanesMethod
        The underlying Kane's-method object (expressed in the time-dependent
        ``q_t``/``u_t``), e.g. for linearisation.
    t, q_t, u_t : sympy objects
        Time symbol and the dynamic symbols ``q(t)``, ``u(t)`` used by
        ``kane``.
    """

    q: tuple[sm.Symbol, sm.Symbol, sm.Symbol]
    u: tuple[sm.Symbol, sm.Symbol, sm.Symbol]
    tau: tuple[sm.Symbol, sm.Symbol, sm.Symbol]
    d: tuple[sm.Symbol, sm.Symbol, sm.Symbol]
    J_O: sm.ImmutableMatrix
    J_M: sm.ImmutableMatrix
    J_I: sm.ImmutableMatrix
    J_p: sm.ImmutableMatrix
    J_O_entries: tuple[sm.Symbol, ...]
    J_M_entries: tuple[sm.Symbol, ...]
    J_I_entries: tuple[sm.Symbol, ...]
    J_p_entries: tuple[sm.Symbol, ...]
    m: sm.Symbol
    r: tuple[sm.Symbol, sm.Symbol, sm.Symbol]
    g: sm.Symbol
    mass_matrix: sm.ImmutableMatrix
    forcing: sm.ImmutableMatrix
    kinetic_energy: sm.Expr
    potential_energy: sm.Expr
    kane: me.KanesMethod = field(repr=False)
    t: sm.Symbol = field(repr=False)
    q_t: tuple = field(repr=False)
    u_t: tuple = field(repr=False)


def _inertia_symbols(name: str) -> tuple[sm.Symbol, ...]:
    """Six real symbols ``name_xx, name_yy, name_zz, name_xy, name_yz, name_xz``."""
    return sm.symbols(f"{name}_xx {name}_yy {name}_zz {name}_xy {name}_yz {name}_xz", real=True)


def _symmetric(entries: tuple[sm.Symbol, ...]) -> sm.ImmutableMatrix:
    """Symmetric 3x3 matrix from six entries in :data:`INERTIA_ENTRY_ORDER`."""
    mat = sm.zeros(3, 3)
    for (i, j), s in zip(INERTIA_ENTRY_ORDER, entries, strict=True):
        mat[i, j] = s
        mat[j, i] = s
    return sm.ImmutableMatrix(mat)


@functools.lru_cache(maxsize=1)
def derive() -> SymbolicModel:
    """Derive the equations of motion with Kane's method.

    The derivation runs once per process (cached) and takes well under a
    second.  No simplification is applied; the expressions are exact.

    Returns
    -------
    SymbolicModel
        Symbols, ``M(q)``, ``F(q, u, tau)``, ``T`` and ``V``.
    """
    t = me.dynamicsymbols._t  # noqa: SLF001 - sympy.physics.mechanics's documented time symbol
    q_t = tuple(me.dynamicsymbols("theta psi phi"))
    u_t = tuple(me.dynamicsymbols("theta_u psi_u phi_u"))

    base = me.ReferenceFrame("B")
    outer = me.ReferenceFrame("O")
    middle = me.ReferenceFrame("M")
    inner = me.ReferenceFrame("I")
    # orient_axis(parent, axis, angle): parent.dcm(child) = Rx/Ry/Rz(angle),
    # i.e. the child -> parent matrix of the project's convention.
    outer.orient_axis(base, base.x, q_t[0])
    middle.orient_axis(outer, outer.y, q_t[1])
    inner.orient_axis(middle, middle.z, q_t[2])
    outer.set_ang_vel(base, u_t[0] * base.x)
    middle.set_ang_vel(outer, u_t[1] * outer.y)
    inner.set_ang_vel(middle, u_t[2] * middle.z)

    centre = me.Point("C")
    centre.set_vel(base, 0)

    eO, eM, eI, eP = (_inertia_symbols(n) for n in ("J_O", "J_M", "J_I", "J_p"))
    m, g = sm.symbols("m g", real=True)
    r = sm.symbols("r_x r_y r_z", real=True)
    d = sm.symbols("d_theta d_psi d_phi", real=True)
    tau = sm.symbols("tau_theta tau_psi tau_phi", real=True)

    payload_pt = centre.locatenew("P", r[0] * inner.x + r[1] * inner.y + r[2] * inner.z)
    payload_pt.v2pt_theory(centre, base, inner)

    bodies = [
        me.RigidBody("outer", centre, outer, 0, (me.inertia(outer, *eO), centre)),
        me.RigidBody("middle", centre, middle, 0, (me.inertia(middle, *eM), centre)),
        me.RigidBody("inner", centre, inner, 0, (me.inertia(inner, *eI), centre)),
        me.RigidBody("payload", payload_pt, inner, m, (me.inertia(inner, *eP), payload_pt)),
    ]

    # Net joint torques (actuator minus viscous damping); each acts on the
    # child ring and, reversed, on its parent.
    t_o, t_m, t_i = (tau[k] - d[k] * u_t[k] for k in range(3))
    loads = [
        (outer, t_o * base.x - t_m * outer.y),
        (middle, t_m * outer.y - t_i * middle.z),
        (inner, t_i * middle.z),
        (payload_pt, m * g * base.y),
    ]

    kane = me.KanesMethod(
        base,
        q_ind=list(q_t),
        u_ind=list(u_t),
        kd_eqs=[q_t[k].diff(t) - u_t[k] for k in range(3)],
    )
    kane.kanes_equations(bodies, loads)

    kinetic = sum(b.kinetic_energy(base) for b in bodies)
    potential = -m * g * payload_pt.pos_from(centre).dot(base.y)

    q = sm.symbols("theta psi phi", real=True)
    u = sm.symbols("theta_dot psi_dot phi_dot", real=True)
    # Replace derivatives first (qdot = u), then the functions themselves.
    to_plain = {q_t[k].diff(t): u[k] for k in range(3)}
    to_plain.update({u_t[k]: u[k] for k in range(3)})
    to_plain.update({q_t[k]: q[k] for k in range(3)})

    def plain(expr):
        return me.msubs(expr, to_plain)

    return SymbolicModel(
        q=q,
        u=u,
        tau=tau,
        d=d,
        J_O=_symmetric(eO),
        J_M=_symmetric(eM),
        J_I=_symmetric(eI),
        J_p=_symmetric(eP),
        J_O_entries=eO,
        J_M_entries=eM,
        J_I_entries=eI,
        J_p_entries=eP,
        m=m,
        r=r,
        g=g,
        mass_matrix=sm.ImmutableMatrix(plain(kane.mass_matrix)),
        forcing=sm.ImmutableMatrix(plain(kane.forcing)),
        kinetic_energy=plain(kinetic),
        potential_energy=plain(potential),
        kane=kane,
        t=t,
        q_t=q_t,
        u_t=u_t,
    )


# ---------------------------------------------------------------------------
# numeric layer
# ---------------------------------------------------------------------------


def _vec3(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise InputError(f"{name} must have shape (3,), got shape {arr.shape}")
    return arr


def _scalar(name: str, value) -> float:
    arr = np.asarray(value, dtype=float)
    if arr.shape != ():
        raise InputError(f"{name} must be a scalar (shape ()), got shape {arr.shape}")
    return float(arr)


def _inertia(name: str, value) -> list[float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3, 3):
        raise InputError(f"{name} must have shape (3, 3), got shape {arr.shape}")
    scale = float(np.max(np.abs(arr)))
    if float(np.max(np.abs(arr - arr.T))) > 1e-9 * scale:
        raise InputError(f"{name} must be a symmetric 3x3 inertia tensor, got {arr.tolist()}")
    return [float(arr[i, j]) for i, j in INERTIA_ENTRY_ORDER]


@dataclass(frozen=True, eq=False)
class NumericModel:
    """Numpy functions generated from a :class:`SymbolicModel`.

    Argument conventions (all functions): ``q``, ``qd``, ``tau``, ``r``, ``d``
    are array-likes of shape ``(3,)``; ``J_O``, ``J_M``, ``J_I``, ``J_p`` are
    symmetric ``(3, 3)`` arrays (outer ring in ``O``, middle in ``M``, inner
    ring alone in ``I``, all about the centre; payload in ``I`` about its own
    mass centre); ``m`` and ``g`` are scalars.  A wrong shape, or a
    non-symmetric inertia, raises :class:`ValueError`
    (:class:`spheresim.errors.InputError`) naming the argument.

    Methods
    -------
    mass_matrix(q, J_O, J_M, J_I, J_p, m, r) -> ndarray (3, 3)
    forcing(q, qd, tau, J_O, J_M, J_I, J_p, m, r, g, d) -> ndarray (3,)
        ``tau - C(q, qd) qd - G(q) - d * qd``.
    kinetic_energy(q, qd, J_O, J_M, J_I, J_p, m, r) -> float
    potential_energy(q, m, r, g) -> float
    """

    model: SymbolicModel = field(repr=False)
    _mass: Callable = field(repr=False)
    _forcing: Callable = field(repr=False)
    _kinetic: Callable = field(repr=False)
    _potential: Callable = field(repr=False)

    def mass_matrix(self, q, J_O, J_M, J_I, J_p, m, r) -> np.ndarray:
        """Mass matrix ``M(q)``.

        Parameters
        ----------
        q : array_like, shape (3,)
            Joint angles ``(theta, psi, phi)``, rad.
        J_O, J_M, J_I, J_p : array_like, shape (3, 3)
            Inertia tensors, kg·m².
        m : float
            Payload mass, kg.
        r : array_like, shape (3,)
            Payload offset in inner-frame coordinates, m.

        Returns
        -------
        numpy.ndarray, shape (3, 3)
        """
        args = (
            *_vec3("q", q),
            *_inertia("J_O", J_O),
            *_inertia("J_M", J_M),
            *_inertia("J_I", J_I),
            *_inertia("J_p", J_p),
            _scalar("m", m),
            *_vec3("r", r),
        )
        return np.asarray(self._mass(*args), dtype=float).reshape(3, 3)

    def forcing(self, q, qd, tau, J_O, J_M, J_I, J_p, m, r, g, d) -> np.ndarray:
        """Forcing vector ``F = tau - C(q, qd) qd - G(q) - d * qd``.

        Parameters
        ----------
        q, qd : array_like, shape (3,)
            Joint angles (rad) and rates (rad/s).
        tau : array_like, shape (3,)
            Joint torques ``(outer, middle, inner)``, N·m.
        J_O, J_M, J_I, J_p : array_like, shape (3, 3)
            Inertia tensors, kg·m².
        m : float
            Payload mass, kg.
        r : array_like, shape (3,)
            Payload offset in inner-frame coordinates, m.
        g : float
            Gravitational acceleration along base ``+y``, m/s².
        d : array_like, shape (3,)
            Viscous joint damping, N·m·s/rad.

        Returns
        -------
        numpy.ndarray, shape (3,)
        """
        args = (
            *_vec3("q", q),
            *_vec3("qd", qd),
            *_vec3("tau", tau),
            *_inertia("J_O", J_O),
            *_inertia("J_M", J_M),
            *_inertia("J_I", J_I),
            *_inertia("J_p", J_p),
            _scalar("m", m),
            *_vec3("r", r),
            _scalar("g", g),
            *_vec3("d", d),
        )
        return np.asarray(self._forcing(*args), dtype=float).reshape(3)

    def kinetic_energy(self, q, qd, J_O, J_M, J_I, J_p, m, r) -> float:
        """Kinetic energy ``T(q, qd)`` of rings and payload, J.

        Parameters are as for :meth:`forcing`.

        Returns
        -------
        float
        """
        args = (
            *_vec3("q", q),
            *_vec3("qd", qd),
            *_inertia("J_O", J_O),
            *_inertia("J_M", J_M),
            *_inertia("J_I", J_I),
            *_inertia("J_p", J_p),
            _scalar("m", m),
            *_vec3("r", r),
        )
        return float(self._kinetic(*args))

    def potential_energy(self, q, m, r, g) -> float:
        """Gravitational potential energy ``V(q) = -m g_B . p_B``, J.

        Parameters are as for :meth:`forcing`.

        Returns
        -------
        float
        """
        args = (*_vec3("q", q), _scalar("m", m), *_vec3("r", r), _scalar("g", g))
        return float(self._potential(*args))


def _lambdify(args, expr) -> Callable:
    return sm.lambdify(args, expr, modules="numpy", cse=True)


@functools.lru_cache(maxsize=8)
def _numeric_cached(model: SymbolicModel) -> NumericModel:
    s = model
    inertias = (*s.J_O_entries, *s.J_M_entries, *s.J_I_entries, *s.J_p_entries)
    mass_args = (*s.q, *inertias, s.m, *s.r)
    forcing_args = (*s.q, *s.u, *s.tau, *inertias, s.m, *s.r, s.g, *s.d)
    kinetic_args = (*s.q, *s.u, *inertias, s.m, *s.r)
    potential_args = (*s.q, s.m, *s.r, s.g)
    return NumericModel(
        model=model,
        _mass=_lambdify(mass_args, s.mass_matrix),
        _forcing=_lambdify(forcing_args, s.forcing),
        _kinetic=_lambdify(kinetic_args, s.kinetic_energy),
        _potential=_lambdify(potential_args, s.potential_energy),
    )


def numeric(model: SymbolicModel | None = None) -> NumericModel:
    """Lambdified (numpy) functions of a symbolic model, generated once.

    Parameters
    ----------
    model : SymbolicModel, optional
        Defaults to :func:`derive` ``()``.

    Returns
    -------
    NumericModel
        Cached per model object.
    """
    return _numeric_cached(derive() if model is None else model)


def forward_dynamics(q, qd, tau, *, J_O, J_M, J_I, J_p, m, r, g, d) -> np.ndarray:
    """Joint accelerations ``qddot`` solving ``M(q) qddot = F(q, qd, tau)``.

    Parameters
    ----------
    q, qd : array_like, shape (3,)
        Joint angles (rad) and rates (rad/s), order ``(theta, psi, phi)``.
    tau : array_like, shape (3,)
        Joint torques ``(outer, middle, inner)``, N·m.
    J_O, J_M, J_I, J_p, m, r, g, d
        Keyword-only machine parameters, as in :meth:`NumericModel.forcing`.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``qddot``, rad/s².
    """
    num = numeric()
    mass = num.mass_matrix(q, J_O, J_M, J_I, J_p, m, r)
    force = num.forcing(q, qd, tau, J_O, J_M, J_I, J_p, m, r, g, d)
    return np.linalg.solve(mass, force)
