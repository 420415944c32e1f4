"""Plots and the animation of a flown maneuver (``spheresim fly --out DIR``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..model.kinematics import ring_orientations
from ..model.machine import AXES
from ..rotations import angle_between
from ..sources.base import euler321_to_R
from .perception_figures import plot_perception
from .thesis_figures import save_figure

__all__ = ["FLY_FILES", "animate", "cockpit_R_nb", "continuous_euler_deg", "plot_all",
           "tilt_angles_deg"]

#: Every file ``spheresim fly --out DIR`` writes (docs/outputs.md): checked before the flight,
#: so that none of them is a directory there (tests hold the list to what a run writes).
FLY_FILES = ("trace.csv", "summary.json", "aircraft_vs_cockpit.png", "tracking.png",
             "effort.png", "perception.png", "felt_force.png", "animation.gif")


def tilt_angles_deg(up_I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll (deg) relative to gravity, from the 'up' direction in cockpit axes
    (x right, y down, z forward): what an attitude indicator shows. Roll is unwrapped."""
    x, y, z = up_I[:, 0], up_I[:, 1], up_I[:, 2]
    pitch = np.degrees(np.arcsin(np.clip(z, -1, 1)))
    roll = np.degrees(np.unwrap(np.arctan2(x, -y)))
    return pitch, roll


#: Within this many degrees of the vertical, roll and heading are not defined one by one (only
#: heading - roll at +90 deg pitch, heading + roll at -90 deg): roll is held there. The shown
#: orientation is then off by at most pi x this angle (the roll held, times the distance to the
#: vertical); everywhere else it is exact.
NEAR_VERTICAL_DEG = 1.0


def continuous_euler_deg(euler_rad: np.ndarray, *,
                         start_near_rad: np.ndarray | None = None) -> np.ndarray:
    """Euler 3-2-1 angles made continuous through the vertical, degrees.

    Every orientation has two Euler triples, ``(roll, pitch, heading)`` and
    ``(roll + 180, 180 - pitch, heading + 180)`` (deg). Recorders give the one with
    ``|pitch| <= 90``, so in a loop pitch draws a triangle while roll and heading jump by 180 at
    the vertical: a roll that never happened. Here each sample takes, of the triples whose pitch
    steps by no more than the nose moved since the sample before (plus the allowance of
    :data:`NEAR_VERTICAL_DEG`: over the top only where the nose passed through, or nearly
    through, the vertical), the one whose roll and heading are nearest the previous sample's
    (a loop keeps climbing through 90 deg; a nose passing beside the vertical stays below it),
    and the multiples of 360 deg nearest to the previous sample; within
    :data:`NEAR_VERTICAL_DEG` of the vertical, where only heading -+ roll is defined, the
    triple nearest the pitch extrapolated from the two samples before, roll held and heading
    carrying that combination. The first sample keeps its roll and pitch and its
    heading in (-180, 180], so a right roll is positive as in the recorder's column.

    Parameters
    ----------
    euler_rad : numpy.ndarray, shape (N, 3)
        ``roll, pitch, heading`` (rad), any branch.
    start_near_rad : numpy.ndarray, shape (3,), optional
        Choose the first sample's triple (branch and multiples of 360 deg) nearest to this one,
        e.g. the aircraft's, so that the cockpit's curve starts on the aircraft's branch.

    Returns
    -------
    numpy.ndarray, shape (N, 3)
        ``roll, pitch, heading`` (deg), continuous.
    """
    e = np.asarray(euler_rad, dtype=float).reshape(-1, 3)
    out = np.empty_like(e)
    if len(e) == 0:
        return out
    two_pi = 2.0 * np.pi

    def near(a, ref):
        return a + two_pi * np.round((ref - a) / two_pi)

    out[0] = e[0]
    out[0, 2] = near(e[0, 2], 0.0)
    if start_near_rad is not None:
        ref = np.asarray(start_near_rad, dtype=float).reshape(3)
        r, p, h = e[0]
        cands = [np.array([near(c[0], ref[0]), near(c[1], ref[1]), near(c[2], ref[2])])
                 for c in ((r, p, h), (r + np.pi, np.pi - p, h + np.pi))]
        out[0] = min(cands, key=lambda c: float(np.sum((c - ref) ** 2)))
    vertical = np.sin(np.radians(90.0 - NEAR_VERTICAL_DEG))
    allowance = np.radians(NEAR_VERTICAL_DEG)
    # The nose's direction (body x in NED) of each sample: the same for both triples.
    nose = np.ascontiguousarray(euler321_to_R(e[:, 0], e[:, 1], e[:, 2])[:, :, 0])
    for k in range(1, len(e)):
        prev = out[k - 1]
        pred = prev[1] + (prev[1] - out[k - 2, 1] if k >= 2 else 0.0)
        r, p, h = e[k]
        flips = ((r, p, h), (r + np.pi, np.pi - p, h + np.pi))
        # A triple may step its pitch by no more than the nose moved (plus the near-vertical
        # allowance): over the top only where the nose passed (nearly) through the vertical.
        moved = angle_between(nose[k], nose[k - 1]) + allowance
        ok = [c for c in flips if abs(near(c[1], prev[1]) - prev[1]) <= moved]
        ok = ok or [min(flips, key=lambda c: abs(near(c[1], prev[1]) - prev[1]))]
        if abs(np.sin(p)) > vertical:  # roll and heading undefined: keep the pitch's trend
            r, p, h = min(ok, key=lambda c: abs(near(c[1], pred) - pred))
        else:
            # The triple nearest the previous one in roll and heading: a loop through the
            # vertical keeps them (the other triple jumps by 180 deg in both).
            r, p, h = min(ok, key=lambda c: (abs(near(c[0], prev[0]) - prev[0])
                                             + abs(near(c[2], prev[2]) - prev[2])))
        p = near(p, prev[1])
        s = np.sin(p)
        if abs(s) > vertical:
            # heading - roll (nose up) or heading + roll (nose down) is what the attitude fixes
            comb = h - np.sign(s) * r
            r = prev[0]
            h = comb + np.sign(s) * r
        out[k] = (near(r, prev[0]), p, near(h, prev[2]))
    return np.degrees(out)


def _euler_of(R_nb: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, heading (rad) of body-to-NED matrices (scipy's intrinsic ZYX)."""
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():
        # At the vertical scipy warns of the gimbal lock and sets one angle to zero: the
        # orientation is still right, and continuous_euler_deg handles that case.
        warnings.simplefilter("ignore", UserWarning)
        hpr = Rotation.from_matrix(np.asarray(R_nb).reshape(-1, 3, 3)).as_euler("ZYX")
    return hpr[:, ::-1]


def cockpit_R_nb(res) -> np.ndarray:
    """The cockpit's orientation read as an aircraft attitude (body-to-NED, (N, 3, 3)): the
    inverse of docs/conventions.md's map, ``P^T R_BI P``."""
    from ..cueing.attitude import P

    return np.einsum("ji,njk,kl->nil", P, res.cockpit_R_BI(), P)


def plot_all(res, out_dir: Path) -> dict[str, str]:
    """Write the fly plots; returns name -> file name."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t = res.t
    files = {}

    # Aircraft vs cockpit. Attitude in two forms that never jump: the Euler angles of
    # trace.csv made continuous through the vertical, and the direction of gravity in the
    # pilot's axes (a unit vector: continuous whatever the attitude).
    fig = Figure(figsize=(9, 13))
    ac_R = np.asarray(res.trace.R_nb)
    ck_R = cockpit_R_nb(res)
    ac_eul = continuous_euler_deg(np.asarray(res.trace.euler_rad))
    # the cockpit's curve starts on the aircraft's branch (and turn count)
    ck_eul = continuous_euler_deg(_euler_of(ck_R), start_near_rad=np.radians(ac_eul[0]))
    fig.suptitle(f"{res.trace.name}: aircraft (solid) vs cockpit (dashed), {res.cueing} "
                 "cueing", fontsize=10)
    ax = fig.add_subplot(5, 1, 1)
    ax.set_title("Euler 3-2-1 angles as trace.csv's aircraft_*_deg (right roll, nose up "
                 "positive), continuous through the vertical", fontsize=8, loc="left")
    for k, name in ((0, "roll"), (1, "pitch")):
        ax.plot(t, ac_eul[:, k], color=f"C{k}", label=f"aircraft {name}")
        ax.plot(t, ck_eul[:, k], "--", color=f"C{k}", label=f"cockpit {name}")
    ax.set(ylabel="Euler angle (deg)")
    ax.legend(fontsize=7, ncol=2)
    ax = fig.add_subplot(5, 1, 2)
    ax.plot(t, ac_eul[:, 2], color="C2", label="aircraft heading")
    ax.plot(t, ck_eul[:, 2], "--", color="C2", label="cockpit heading")
    ax.set(ylabel="heading (deg)")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(5, 1, 3)
    # Gravity in body axes is the third row of R_nb: (-sin pitch, sin roll cos pitch,
    # cos roll cos pitch): "right" is positive in a right bank, "forward" negative nose up.
    for k, name in enumerate(("forward", "right", "down")):
        ax.plot(t, ac_R[:, 2, k], color=f"C{k + 3}", label=f"{name}")
        ax.plot(t, ck_R[:, 2, k], "--", color=f"C{k + 3}")
    ax.set(ylabel="gravity direction\nin pilot's axes", ylim=(-1.1, 1.1))
    ax.legend(fontsize=7, ncol=3, title="component (dashed: cockpit)", title_fontsize=7)
    ax.set_title("unit vector of gravity in the pilot's forward/right/down axes: what attitude "
                 "cueing reproduces; continuous at any attitude", fontsize=8, loc="left")
    ax = fig.add_subplot(5, 1, 4)
    # Yaw rate about the pilot's own vertical: body r = cockpit y (down) component.
    ax.plot(t, np.degrees(res.aircraft_omega_I()[:, 1]), label="aircraft r")
    ax.plot(t, np.degrees(res.cockpit_omega_I()[:, 1]), "--", label="cockpit")
    ax.set(ylabel="yaw rate (deg/s)")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(5, 1, 5)
    felt = res.felt_gravity_I()
    up_err = np.degrees(np.arccos(np.clip(np.sum(felt * res.aircraft_gravity_I(), 1), -1, 1)))
    ax.plot(t, up_err, label="vs the aircraft's attitude (gravity direction)")
    sf = res.aircraft_sf_direction_I()
    if sf is not None:
        sf_err = np.degrees(np.arccos(np.clip(np.sum(felt * sf, 1), -1, 1)))
        ax.plot(t, sf_err, label="vs the aircraft's specific force (what the pilot felt)")
    ax.set(ylabel="felt force direction\nerror (deg)", xlabel="time (s)")
    ax.legend(fontsize=7)
    for a in fig.axes:
        a.grid(alpha=0.3)
    files["aircraft_vs_cockpit"] = save_figure(fig, out_dir / "aircraft_vs_cockpit.png").name

    # Joint angles and tracking error.
    fig = Figure(figsize=(9, 7))
    ax = fig.add_subplot(2, 1, 1)
    for j, n in enumerate(("theta (outer)", "psi (middle)", "phi (inner)")):
        ax.plot(t, np.degrees(res.q[:, j]), label=n)
        ax.plot(t, np.degrees(res.q_target[:, j]), ":", color=f"C{j}")
    ax.set(ylabel="joint angle (deg)", title="joint angles (dotted: cueing target)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 1, 2)
    for j, axis in enumerate(AXES):
        ax.plot(t, np.degrees(res.q_ref[:, j] - res.q[:, j]), label=axis)
    ax.set(ylabel="tracking error (deg)", xlabel="time (s)",
           title=f"reference minus actual ({res.controller})")
    ax.legend(fontsize=8)
    for a in fig.axes:
        a.grid(alpha=0.3)
    files["tracking"] = save_figure(fig, out_dir / "tracking.png").name

    # Torque, current, command (voltage, or a servo drive's current demand) against the limits.
    from ..model.actuators import MotorSet

    fig = Figure(figsize=(9, 8))
    m = res.machine
    motors = MotorSet.from_machine(m)
    units = sorted(set(motors.command_units))
    for row, (label, data, limit) in enumerate((
        ("motor torque (N m)", res.shaft_torque, m.motor_array("peak_torque")),
        ("current (A)", res.x[:, 6:9], m.motor_array("current_limit")),
        ("voltage (V)" if units == ["V"] else f"command ({' or '.join(units)})", res.v,
         motors.command_limit),
    )):
        ax = fig.add_subplot(3, 1, row + 1)
        for j, axis in enumerate(AXES):
            ax.plot(t, data[:, j], label=axis, color=f"C{j}")
            for s in (1, -1):
                ax.axhline(s * limit[j], color=f"C{j}", ls="--", lw=0.7)
        ax.set(ylabel=label)
        ax.grid(alpha=0.3)
        if row == 0:
            ax.legend(fontsize=8)
            ax.set_title("motor effort (dashed: limits)")
    ax.set_xlabel("time (s)")
    files["effort"] = save_figure(fig, out_dir / "effort.png").name
    files.update(plot_perception(res, out_dir))  # what the pilot perceives
    return files


def _circle(n: int = 60) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n)
    return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)])


def _aircraft_polygons() -> list[tuple[np.ndarray, str]]:
    """A simple jet in body axes (x forward, y right, z down), as (3, K) polygons with colours:
    fuselage, swept wings and tailplane in the wing plane, the fin upwards (-z), so nose, wings
    and the top side read at a glance."""
    fuselage = np.array([[1.0, 0, 0], [0.7, 0.08, 0], [-0.8, 0.07, 0], [-0.8, -0.07, 0],
                         [0.7, -0.08, 0]]).T
    wings = np.array([[0.3, 0.07, 0], [-0.25, 0.85, 0], [-0.4, 0.85, 0], [-0.3, 0.07, 0],
                      [-0.3, -0.07, 0], [-0.4, -0.85, 0], [-0.25, -0.85, 0],
                      [0.3, -0.07, 0]]).T
    tail = np.array([[-0.55, 0.06, 0], [-0.8, 0.35, 0], [-0.85, 0.35, 0], [-0.8, 0.0, 0],
                     [-0.85, -0.35, 0], [-0.8, -0.35, 0], [-0.55, -0.06, 0]]).T
    fin = np.array([[-0.5, 0, 0], [-0.8, 0, -0.4], [-0.9, 0, -0.4], [-0.8, 0, 0]]).T
    return [(fuselage, "0.35"), (wings, "tab:blue"), (tail, "tab:blue"), (fin, "tab:red")]


def animate(res, path: Path, *, fps: int = 10, max_frames: int = 250) -> Path:
    """GIF of the three rings moving (left) beside the aircraft attitude (right).

    Left: the rings in the machine's frame seen from the side (up is up), each ring's colour in
    the legend, the pilot's seat and facing direction in the inner ring. Right: the aircraft in
    north-east-up axes (fin red, on its top side). Both views share the mapping of
    docs/conventions.md (base x = east, base z = north), so a nose-up pitch looks the same in both.
    """
    from PIL import Image

    frames = animation_frames(res, fps=fps, max_frames=max_frames)
    images = [Image.fromarray(f, "RGBA") for f in frames]
    images[0].save(str(path), save_all=True, append_images=images[1:],
                   duration=round(1000 / fps), loop=0)
    return path


def animation_frames(res, *, fps: int = 10, max_frames: int = 250,
                     blit: bool = True) -> list[np.ndarray]:
    """The frames of :func:`animate`, each an (H, W, 4) uint8 RGBA image.

    ``blit`` (the default) draws the still parts (axes, panes, ticks, legend) once and only the
    moving ones (rings, seat, aircraft, title) on a copy of that background per frame, 10-20x
    faster than drawing the whole figure each frame (``blit=False``, the reference the tests
    compare it with): the 3D axes' ticks and labels were nearly all of a frame's cost.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    t = res.t
    step = max(1, round((len(t) / max(1.0, t[-1] - t[0])) / fps))
    idx = np.arange(0, len(t), step)[:max_frames]
    fig = Figure(figsize=(9, 4.6), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax1 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    diam = np.array([s.diameter for s in res.machine.spheres]) / 2
    circle = _circle()
    # Each ring drawn as the belt that carries its bearings: the outer one those to the base
    # (x) and to the middle ring (y), the middle one those to the outer (y) and inner (z) rings,
    # the inner one its bearings (z) and the cockpit's forward axis (z) with x.
    belts = [circle,            # outer: x-y plane
             circle[[2, 0, 1]],  # middle: y-z plane
             circle[[0, 2, 1]]]  # inner: x-z plane
    colors = ("gold", "orchid", "c")
    labels = ("outer ring: pitch (theta)", "middle ring: yaw (psi)", "inner ring: roll (phi)")
    # Draw in the machine's frame but show base y (down) as the plot's -z (up).
    view = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    p_mat = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    lines1 = [ax1.plot([], [], [], color=c, lw=2, label=lab)[0]
              for c, lab in zip(colors, labels, strict=True)]
    facing = ax1.plot([], [], [], color="tab:red", lw=2.5, marker=">", markevery=[1],
                      label="pilot faces (cockpit forward)")[0]
    seat = ax1.plot([], [], [], color="k", lw=3, label="seat back (pilot's head up)")[0]
    ax1.legend(loc="upper left", fontsize=6.5, bbox_to_anchor=(-0.15, 1.02), framealpha=0.6)
    polys = _aircraft_polygons()
    ac = Poly3DCollection([p.T for p, _ in polys], facecolors=[c for _, c in polys],
                          edgecolors="k", linewidths=0.5, alpha=0.9)
    ax2.add_collection3d(ac)
    nose = ax2.plot([], [], [], "o", color="k", ms=3)[0]
    for ax, lim in ((ax1, diam[0] * 1.05), (ax2, 1.0)):
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(-lim, lim)
        ax.set_box_aspect((1, 1, 1))
        ax.tick_params(labelsize=6, pad=0)
    ax1.set(xlabel="x: right (m)", ylabel="z: forward at home (m)", zlabel="up (m)")
    ax2.set(xlabel="east", ylabel="north", zlabel="up")
    for ax in (ax2,):
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
    ax1.set_title("spheresim rings", fontsize=9)
    ax2.set_title("aircraft (fin red, on top)", fontsize=9)
    title = fig.suptitle("", fontsize=9)
    moving = [(ax1, a) for a in (*lines1, facing, seat)] + [(ax2, ac), (ax2, nose),
                                                            (None, title)]

    def update(k):
        rs = ring_orientations(res.q[k])
        for j in range(3):
            pts = view @ rs[j] @ (diam[j] * belts[j])
            lines1[j].set_data_3d(pts[0], pts[1], pts[2])
        # cockpit axes: x right, y down, z forward
        fwd = view @ rs[2] @ np.array([[0, 0, 0], [0, 0, diam[2] * 0.8]]).T
        facing.set_data_3d(fwd[0], fwd[1], fwd[2])
        back = view @ rs[2] @ np.array([[0, 0.25, -0.1], [0, -0.45, -0.1]]).T * diam[2]
        seat.set_data_3d(back[0], back[1], back[2])
        # Body -> NED -> machine base frame (x east, y down, z north) -> view.
        to_view = view @ p_mat @ np.asarray(res.trace.R_nb[k])
        ac.set_verts([(to_view @ p).T for p, _ in polys])
        tip = to_view @ np.array([1.0, 0, 0])
        nose.set_data_3d([tip[0]], [tip[1]], [tip[2]])
        title.set_text(f"{res.trace.name}   t = {t[k]:5.1f} s")

    out = []
    if not blit:
        for k in idx:
            update(k)
            canvas.draw()
            out.append(np.array(canvas.buffer_rgba()))
        return out
    # The still parts once: animated artists are left out of a full draw. The axes' view
    # never changes, so their projection (set by that draw) holds for every frame.
    for _, a in moving:
        a.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    for k in idx:
        update(k)
        canvas.restore_region(background)
        for ax, a in moving:
            if isinstance(a, Poly3DCollection):
                a.do_3d_projection()
            (ax or fig).draw_artist(a)
        out.append(np.array(canvas.buffer_rgba()))
    return out
