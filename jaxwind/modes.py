"""Closed-loop modes: the discrete closed-loop map linearised at the trim (docs/MODEL.md 4.0-4.1).

The map is one control step of the engine (``simulation.closed_loop_step``: sensors without noise,
pitch and torque control, the actuator and the RK4 sub-steps) at a constant wind, from the state of
the plant, of both controllers and of the actuator command held over the step. ``jax.jacfwd`` gives
its Jacobian ``A`` at the trim of each wind; every eigenvalue ``z`` of ``A`` is a mode with the
continuous-time equivalent ``s = log(z)/Ts``: frequency ``|Im s|/(2 pi)`` (Hz) and damping ratio
``-Re s/|s|`` (negative: the mode grows). A mode is labelled by the state group with the largest
participation factor ``|v_i w_i|`` (right and left eigenvectors): the drivetrain torsion, the tower,
the pitch actuator, the converter, the pitch loop (rotor speed and pitch controller), the torque
controller. OpenFAST users know this as linearisation; here it is of the closed loop.
"""

from __future__ import annotations

from typing import Dict, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import _io

#: State groups for the labels: the label of a mode is the group with the largest participation.
GROUPS = {
    "torsion": ("plant.torsion_angle", "plant.gen_speed"),
    "blade edge": ("plant.edge_angle", "plant.edge_rate"),
    "tower": ("plant.tower_position", "plant.tower_velocity"),
    "actuator": ("plant.pitch_deg", "plant.pitch_rate_deg", "drive.pitch_cmd_deg"),
    "converter": ("plant.gen_torque",),
    "pitch loop": ("plant.rotor_speed", "pitch_ctrl."),
    "torque controller": ("torque_ctrl.",),
}


def _group_of(name: str) -> str:
    for group, members in GROUPS.items():
        if any(name == m or (m.endswith(".") and name.startswith(m)) for m in members):
            return group
    return "other"


def discrete_modes(jacobian, dt: float, state_names: Sequence[str]):
    """The modes of the discrete map ``x[k+1] = A x[k]`` sampled every ``dt`` seconds.

    Returns a pandas DataFrame, one row per real eigenvalue or complex-conjugate pair (the one with
    ``Im z >= 0``), sorted by frequency: ``frequency_hz``, ``damping_ratio``, ``eig_abs`` (``|z|``; above
    1 the mode grows per step), ``s_real``/``s_imag`` (1/s), ``label`` (the state group with the
    largest participation, see ``GROUPS``), ``participation`` (its share) and ``dominant_state``.
    A zero eigenvalue (a state that the step overwrites) has damping 1 and frequency 0.
    """
    import pandas as pd

    a = np.asarray(jacobian, dtype=float)
    z, v = np.linalg.eig(a)
    w = np.linalg.inv(v)  # rows: left eigenvectors, normalised so that w v = I
    part = np.abs(v * w.T)  # participation of state i in mode k: |v_ik w_ki|
    part = part / np.maximum(part.sum(axis=0, keepdims=True), 1e-300)
    groups = np.array([_group_of(nm) for nm in state_names])
    rows = []
    for k, zk in enumerate(z):
        if zk.imag < -1e-12 * max(1.0, abs(zk)):
            continue  # the conjugate of a pair already listed
        if abs(zk) < 1e-300:
            s = complex(-np.inf, 0.0)
            freq, zeta = 0.0, 1.0
        else:
            s = np.log(zk) / dt
            freq = abs(s.imag) / (2 * np.pi)
            zeta = -s.real / abs(s) if abs(s) > 0 else 0.0
        by_group = {g: float(part[groups == g, k].sum()) for g in dict.fromkeys(groups)}
        label = max(by_group, key=by_group.get)
        rows.append({"label": label, "frequency_hz": float(freq), "damping_ratio": float(zeta),
                     "eig_abs": float(abs(zk)), "s_real": float(s.real), "s_imag": float(abs(s.imag)),
                     "participation": by_group[label],
                     "dominant_state": state_names[int(np.argmax(part[:, k]))]})
    return pd.DataFrame(rows).sort_values(["frequency_hz", "damping_ratio"]).reset_index(drop=True)


def _float_leaves(tree, prefix):
    """``(paths, leaves, rebuild)``: the floating-point leaves of ``tree`` with dotted names, and a
    function that puts new values of those leaves back (the other leaves stay as they are)."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    idx = [i for i, (_, leaf) in enumerate(flat) if jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.floating)]
    names = []
    for i in idx:
        path = flat[i][0]
        parts = []
        for key in path:
            parts.append(str(getattr(key, "name", getattr(key, "key", getattr(key, "idx", key)))))
        names.append(prefix + ".".join(parts))
    leaves = [flat[i][1] for i in idx]

    def rebuild(values):
        out = [leaf for _, leaf in flat]
        for j, i in enumerate(idx):
            out[i] = values[j]
        return jax.tree_util.tree_unflatten(treedef, out)

    return names, leaves, rebuild


def closed_loop_jacobians(controller, wind_speeds, *, torque=None, params=None, control_dt: float = 0.01,
                          dt: float = 0.01):
    """Jacobians of the closed-loop map at the trim of each wind (float64).

    ``controller`` may hold per-turbine values (shape ``(n_winds,)``, one design per wind). Returns
    ``(A, names, prep)``: ``A`` of shape ``(n_winds, n_states, n_states)``, the state names
    (``plant.*``, ``pitch_ctrl.*``, ``torque_ctrl.*``, ``drive.pitch_cmd_deg``) and the prepared run
    (its ``trim`` holds each operating point). Discrete states (the torque controller's region) are
    held at their trim values.
    """
    from .faults import actuator_dynamics
    from .plant import pack_state, unpack_state
    from .simulation import (PitchDrive, SimConfig, _initial_states, bind, closed_loop_step, prepare,
                             reads_pitch_accel)
    from .wind import ConstantWind

    if not jax.config.jax_enable_x64:
        raise ValueError("the linearisation runs in float64: set JAX_ENABLE_X64=1 or call "
                         "jax.config.update('jax_enable_x64', True) first")
    winds = np.atleast_1d(np.asarray(wind_speeds, dtype=float))
    config = SimConfig(duration_s=control_dt, dt=dt, control_dt=control_dt, noise=False, dtype="float64")
    prep = prepare(controller, ConstantWind(winds), torque=torque, params=params, config=config)
    controller = bind(controller, prep.params_input)
    plant0, cstate0, tstate0 = _initial_states(controller, prep)
    p = prep.params
    t0 = jnp.asarray(0.0)
    dyn = actuator_dynamics(prep.faults, t0, p)
    n = winds.size
    reads = reads_pitch_accel(controller)
    wn2 = jnp.broadcast_to(dyn.wn2, (n,))
    wnxi = jnp.broadcast_to(dyn.wnxi, (n,))
    state0 = {"plant": plant0, "pitch_ctrl": cstate0, "torque_ctrl": tstate0,
              "drive": {"pitch_cmd_deg": plant0.pitch_deg} if reads else {}}
    names, leaves, rebuild = _float_leaves(state0, "")
    x0 = jnp.stack([jnp.broadcast_to(leaf, (n,)) for leaf in leaves])  # (n_states, n)
    v = jnp.asarray(winds)
    ctrl, trq = controller, prep.torque
    n_sub = config.substeps

    def step(x):
        st = rebuild(list(x))
        drive = PitchDrive(st["drive"]["pitch_cmd_deg"], wn2, wnxi) if reads else ()
        res = closed_loop_step(
            ctrl, trq, p, pack_state(st["plant"]), st["pitch_ctrl"], st["torque_ctrl"], drive, v,
            prep.faults, t0, None, control_dt, dt, n_sub)
        new = {"plant": unpack_state(res.plant, p), "pitch_ctrl": res.pitch_ctrl, "torque_ctrl": res.torque_ctrl,
               "drive": {"pitch_cmd_deg": res.drive.pitch_cmd_deg} if reads else {}}
        _, out, _ = _float_leaves(new, "")
        return jnp.stack([jnp.broadcast_to(o, (n,)) for o in out])

    # the turbines are independent, so one tangent that moves state j of every turbine at once gives
    # column j of every turbine's Jacobian: n_states forward passes of the whole batch
    m = x0.shape[0]
    tangents = jnp.broadcast_to(jnp.eye(m, dtype=x0.dtype)[:, :, None], (m, m, n))

    @jax.jit
    def columns(x):
        return jax.vmap(lambda t: jax.jvp(step, (x,), (t,))[1])(tangents)  # (j, i, turbine)

    cols = np.asarray(columns(x0))
    a = np.transpose(cols, (2, 1, 0))  # (turbine, i, j)
    return a, names, prep


def modes(controller, wind_speeds, *, torque=None, params=None, control_dt: float = 0.01, dt: float = 0.01):
    """The closed-loop modes at the trim of each wind: a pandas DataFrame with one row per mode and
    wind (``wind_speed``, ``full_load``, ``pitch_trim_deg``, ``gen_speed_trim`` and the columns of
    ``discrete_modes``), and a column ``mode`` numbering the modes of one wind by frequency."""
    import pandas as pd

    a, names, prep = closed_loop_jacobians(controller, wind_speeds, torque=torque, params=params,
                                           control_dt=control_dt, dt=dt)
    frames = []
    trim = prep.trim
    for i, w in enumerate(np.atleast_1d(np.asarray(wind_speeds, dtype=float))):
        df = discrete_modes(a[i], control_dt, names)
        df.insert(0, "mode", np.arange(len(df)))
        df.insert(0, "gen_speed_trim", float(trim.state.gen_speed[i]))
        df.insert(0, "pitch_trim_deg", float(trim.pitch_deg[i]))
        full = trim.full_load[i] if trim.full_load is not None else True
        df.insert(0, "full_load", bool(full))
        df.insert(0, "wind_speed", float(w))
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


def mode_of(table, label: str, wind_speed: Optional[float] = None, min_frequency_hz: float = 0.0):
    """The rows of ``label`` (at ``wind_speed`` if given) with frequency above ``min_frequency_hz``,
    the least damped first: e.g. ``mode_of(t, "torsion", 18.0).iloc[0].damping_ratio``."""
    sel = table[(table.label == label) & (table.frequency_hz >= min_frequency_hz)]
    if wind_speed is not None:
        sel = sel[np.isclose(sel.wind_speed, wind_speed)]
    return sel.sort_values("damping_ratio")


def campbell_figure(table, path, title: str = ""):
    """Frequency and damping ratio against the wind speed (a Campbell-style diagram) of every
    oscillatory mode and every growing real one, the torsion, tower and pitch-loop modes labelled
    (decaying real modes, damping ratio 1, are in the table only); written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours: Dict[str, str] = {"torsion": "tab:red", "tower": "tab:blue", "pitch loop": "tab:green",
                               "actuator": "tab:orange", "converter": "tab:purple",
                               "torque controller": "tab:brown", "other": "tab:gray"}
    fig, ax = plt.subplots(2, 1, figsize=(9, 8), sharex=True, layout="constrained")
    shown = table[(table.frequency_hz > 1e-6) | (table.damping_ratio < 0)]
    for label, g in shown.groupby("label"):
        c = colours.get(label, "tab:gray")
        ax[0].plot(g.wind_speed, g.frequency_hz, "o", ms=3.5, color=c, label=label)
        ax[1].plot(g.wind_speed, g.damping_ratio, "o", ms=3.5, color=c, label=label)
    ax[0].set_yscale("symlog", linthresh=0.05)
    ax[0].set_ylabel("frequency (Hz)")
    ax[1].set_yscale("symlog", linthresh=1e-3)
    ax[1].axhline(0.0, color="k", lw=0.8)
    ax[1].set_ylabel("damping ratio (-)")
    ax[1].set_xlabel("wind speed (m/s)")
    ax[0].legend(loc="upper center", bbox_to_anchor=(0.5, -0.02), fontsize=8, ncol=7, frameon=False)
    for a in ax:
        a.grid(True, alpha=0.3)
    if title:
        ax[0].set_title(title)
    _io.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
