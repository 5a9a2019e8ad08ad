"""jaxwind's ``rosco`` pitch controller against the compiled ROSCO (``libdiscon.so``), sample by sample.

ROSCO 2.10.6's compiled controller (``libdiscon.so`` from the ``rosco`` wheel: ``pip download rosco
--no-deps`` and unzip it, then pass the folder as ``--rosco-dir``) is driven through its Bladed-style
``avrSWAP`` interface with ctypes, as ROSCO's own ``rosco.toolbox.control_interface.ControllerInterface``
drives it (that class needs WISDEM to import), with a series of generator and rotor speeds; its
torque demand of each sample is fed back as the measured torque and power of the next (what the
wind-speed estimator and the set-point smoother read). jaxwind's ``ROSCOPitch`` of the same DISCON file
replays the same inputs (``jaxwind.rosco.replay``); the pitch commands are compared per mode set:

- ``core``: every optional mode off (``SS_Mode``, ``PS_Mode``, ``PA_Mode`` = 0, no notch);
- ``ss``: set-point smoothing only; ``ps``: peak shaving with the extended Kalman filter only;
- ``notch``: a generator-speed notch at 6.28 rad/s (``F_NotchBetaNum/Den`` 0.0/0.25);
- ``pa``: the second-order pitch-actuator filter (``PA_Mode = 2``);
- ``minpit``: ``PC_MinPit`` = 0.03 rad above ``PC_FinePit`` = 0;
- ``shipped``: the modes as shipped (SS, PS with WE_Mode = 2 for NREL-5MW).

Speed series: ``steps`` (steps, two sines and noise around ``PC_RefSpd``) and closed-loop replays
(``cl12``, ``cl16``: jaxwind's NREL-5MW turbine with this DISCON in IEC class B turbulence at 12 and
16 m/s, the measured generator and rotor speeds). It writes ``runs.parquet`` (one row per mode set
and series: the largest and RMS pitch difference in deg, samples, time with the minimum pitch above
``PC_FinePit``), ``summary.json`` and the short reference series the tests replay without the wheel
(``tests/data/rosco/reference.npz``).

    python studies/rosco_compare.py --rosco-dir /tmp/rosco_whl/pkg
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import shutil
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "rosco_compare"
FIXTURE = ROOT / "tests" / "data" / "rosco" / "NREL-5MW" / "DISCON.IN"
REFERENCE = ROOT / "tests" / "data" / "rosco" / "reference.npz"

#: mode set -> DISCON entries changed from the shipped file
MODE_SETS = {
    "core": {"SS_Mode": 0, "PS_Mode": 0, "PA_Mode": 0},
    "ss": {"PS_Mode": 0, "PA_Mode": 0},
    "ps": {"SS_Mode": 0, "PA_Mode": 0},
    "notch": {"SS_Mode": 0, "PS_Mode": 0, "PA_Mode": 0, "F_NumNotchFilts": 1, "F_NotchFreqs": 6.28,
              "F_NotchBetaNum": 0.0, "F_NotchBetaDen": 0.25, "F_GenSpdNotch_N": 1, "F_GenSpdNotch_Ind": 1},
    "pa": {"SS_Mode": 0, "PS_Mode": 0, "PA_Mode": 2},
    "minpit": {"SS_Mode": 0, "PS_Mode": 0, "PA_Mode": 0, "PC_MinPit": 0.03},
    "shipped": {},
}
DT = float(np.float32(0.01))  # ROSCO reads its step from the single-precision avrSWAP


# --------------------------------------------------------------------------------------------
# DISCON files of the mode sets
# --------------------------------------------------------------------------------------------
def edit_discon(src: Path, changes: dict, out_dir: Path) -> Path:
    """A copy of ``src`` (and its Cp file) in ``out_dir`` with ``changes`` and no debug output."""
    changes = {"LoggingLevel": 0, "Echo": 0, **changes}
    lines, seen = [], set()
    for line in src.read_text(encoding="latin-1").splitlines():
        s = line.strip()
        if s and not s.startswith("!") and "!" in s:
            left, rest = line.split("!", 1)
            name = rest.split()[0] if rest.split() else ""
            if name in changes:
                v = changes[name]
                line = f"{v!s:<20}! {rest}"
                seen.add(name)
        lines.append(line)
    missing = set(changes) - seen
    if missing:
        raise ValueError(f"{src}: no entries {sorted(missing)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "DISCON.IN"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    for cp in src.parent.glob("Cp_Ct_Cq*.txt"):
        shutil.copy(cp, out_dir / cp.name)
    return path


# --------------------------------------------------------------------------------------------
# The compiled controller
# --------------------------------------------------------------------------------------------
def find_libdiscon(rosco_dir) -> Path:
    """``libdiscon.so`` under ``rosco_dir`` (an unpacked ``rosco`` wheel), or of an installed ``rosco``."""
    candidates = []
    if rosco_dir is not None:
        candidates += sorted(Path(rosco_dir).rglob("libdiscon.so"))
    else:
        import importlib.util

        spec = importlib.util.find_spec("rosco")
        if spec is not None and spec.submodule_search_locations:
            candidates += sorted(Path(list(spec.submodule_search_locations)[0]).rglob("libdiscon.so"))
    if not candidates:
        raise SystemExit("no libdiscon.so: pip download rosco --no-deps -d /tmp/rosco_whl, unzip the wheel there "
                         "and pass --rosco-dir /tmp/rosco_whl")
    return candidates[0]


class CompiledROSCO:
    """One instance of the compiled controller (a private copy of the library: ROSCO refuses a second
    first call in one loaded library) driven through ``avrSWAP`` (Bladed interface, 1-based indices
    in the comments, as ``ReadAvrSWAP`` reads them)."""

    def __init__(self, lib: Path, discon: Path, dt: float):
        self._copy = lib.parent / f"libdiscon_{uuid.uuid4().hex[:8]}.so"
        shutil.copy(lib, self._copy)
        self.lib = ctypes.CDLL(str(self._copy))
        self.lib.DISCON.argtypes = [ctypes.POINTER(ctypes.c_float), ctypes.POINTER(ctypes.c_int32),
                                    ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p]
        self.swap = np.zeros(2000, np.float32)
        self.fail = ctypes.c_int32(0)
        self.infile = str(discon).encode()
        self.outname = b"rosco_compare"
        self.msg = ctypes.create_string_buffer(1000)
        self.dt = dt
        self.swap[48] = 1000  # (49) max message length
        self.swap[49] = len(self.infile)  # (50) length of the input file name
        self.swap[50] = len(self.outname)  # (51) length of the output root name
        self.swap[60] = 3  # (61) blades

    def call(self, status, t, gen_speed, rotor_speed, pitch, torque, power, wind):
        s = self.swap
        s[0], s[1], s[2] = status, t, self.dt  # (1) iStatus, (2) time, (3) step
        s[3] = s[32] = s[33] = pitch  # (4), (33), (34) blade pitch (read at the first call only)
        s[14] = power  # (15) electrical power
        s[19], s[20] = gen_speed, rotor_speed  # (20), (21)
        s[22] = torque  # (23) measured generator torque
        s[26] = wind  # (27) hub-height wind
        self.lib.DISCON(s.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), ctypes.byref(self.fail),
                        self.infile, self.outname, self.msg)
        if self.fail.value < 0:
            raise RuntimeError(f"ROSCO: {self.msg.value.decode(errors='replace')}")
        return float(s[41]), float(s[46])  # (42) pitch command of blade 1, (47) torque demand

    def close(self):
        self._copy.unlink(missing_ok=True)


def initial_torque(d: dict, gen_speed: float) -> float:
    """ROSCO's ``SetParameters``: the torque demand before the first call (``VS_FBP = 0``)."""
    if gen_speed > 0.98 * d["PC_RefSpd"]:
        return float(d["VS_RtTq"])
    return float(min(d["VS_RtTq"], d["VS_Rgn2K"] * gen_speed**2))


def run_compiled(lib, discon: Path, gen_speed, rotor_speed, pitch0, wind0):
    """Drive the compiled controller with the speeds: ``(pitch rad, torque N m, inputs)`` where the
    inputs (torque and power fed back from the last demand, float32 as the interface holds them)
    are what jaxwind replays."""
    from jaxwind.rosco import read_discon

    d = read_discon(discon)
    eff = d["VS_GenEff"] / 100.0
    c = CompiledROSCO(lib, discon, DT)
    n = len(gen_speed)
    pitch, torque = np.zeros(n), np.zeros(n)
    tq_in, pw_in = np.zeros(n), np.zeros(n)
    try:
        tq = initial_torque(d, float(np.float32(gen_speed[0])))
        for k in range(n):
            pw = float(np.float32(gen_speed[k])) * tq * eff
            tq_in[k], pw_in[k] = np.float32(tq), np.float32(pw)
            pitch[k], torque[k] = c.call(0 if k == 0 else 1, k * DT, gen_speed[k], rotor_speed[k], pitch0, tq, pw, wind0)
            tq = torque[k]
    finally:
        c.close()
    g32 = np.asarray(gen_speed, np.float32).astype(float)
    r32 = np.asarray(rotor_speed, np.float32).astype(float)
    t0 = initial_torque(d, g32[0])
    return pitch, torque, {"gen_speed": g32, "rotor_speed": r32, "gen_torque": tq_in, "gen_power": pw_in,
                           "torque0": t0, "power0": t0 * g32[0] * eff,
                           "pitch0": float(np.float32(pitch0)), "wind0": float(np.float32(wind0))}


def ctrl_min_pitch(discon: Path) -> float:
    """``PC_MinPit`` of the file (the bound ROSCO's estimator checks its command against), rad."""
    from jaxwind.rosco import read_discon

    d = read_discon(discon)
    return float(d.get("PC_MinPit", d.get("PC_FinePit")))


def run_jaxwind(discon: Path, inputs: dict):
    """jaxwind's ``ROSCOPitch`` and ``ROSCOTorque`` of ``discon`` replaying ``inputs``
    (``jaxwind.rosco.replay``): pitch (rad) and the aux signals with the torque demand (N m)."""
    from jaxwind.rosco import ROSCOPitch, replay
    from jaxwind.rosco import ROSCOTorque

    ctrl = ROSCOPitch.from_discon(discon)
    pitch, aux = replay(ctrl, inputs["gen_speed"], inputs["rotor_speed"], inputs["gen_torque"], inputs["gen_power"],
                        wind_speed0=inputs["wind0"], pitch0_rad=inputs["pitch0"], torque0=inputs["torque0"],
                        power0=inputs["power0"], dt=DT, torque_controller=ROSCOTorque.from_discon(discon))
    return pitch, aux


# --------------------------------------------------------------------------------------------
# Speed series
# --------------------------------------------------------------------------------------------
def steps_series(ref: float, ratio: float, n: int, seed: int = 0):
    """Steps (+-2 %), sines at 0.05 and 0.6 Hz and white noise (0.3 rad/s) around ``ref`` (rad/s)."""
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    steps = 0.02 * np.sign(np.sin(2 * np.pi * t / 20.0))
    g = ref * (1.0 + steps + 0.015 * np.sin(2 * np.pi * 0.05 * t) + 0.005 * np.sin(2 * np.pi * 0.6 * t))
    g = g + 0.3 * rng.standard_normal(n)
    return g, g / ratio


def closed_loop_series(discon: Path, wind_speed: float, duration: float, seed: int):
    """The measured generator and rotor speeds of jaxwind's NREL-5MW turbine with this DISCON in
    IEC class B turbulence at ``wind_speed`` (rad/s, every 0.01 s), and the trim pitch (rad)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxwind as jw
    from jaxwind.registry import turbine
    from jaxwind.rosco import ROSCOPitch

    params = turbine("nrel5mw")
    ctrl = ROSCOPitch.from_discon(discon)
    wind = jw.turbulent_wind(wind_speed, turbulence="B")
    cfg = jw.SimConfig(duration_s=duration, dt=0.01, control_dt=0.01, record_every_s=0.01, dtype="float64",
                       channels=("gen_speed_meas", "rotor_speed", "wind_speed"))
    res = jw.simulate(ctrl, wind, params=params, config=cfg, key=seed)
    tr = res.trajectory(0)
    return (tr["gen_speed_meas"].to_numpy(), tr["rotor_speed"].to_numpy(), math.radians(float(res.trim.pitch_deg[0])),
            float(tr["wind_speed"].to_numpy()[0]))


# --------------------------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rosco-dir", type=Path, default=None, help="an unpacked rosco wheel (holds libdiscon.so)")
    ap.add_argument("--discon", type=Path, default=FIXTURE, help="the DISCON file (default: ROSCO's NREL-5MW)")
    ap.add_argument("--duration", type=float, default=300.0, help="seconds of each series (default 300)")
    ap.add_argument("--reference-samples", type=int, default=3000, help="samples of each stored reference series")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--regenerate", action="store_true", help="simulate the closed-loop series again (else series.npz)")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import pandas as pd

    from jaxwind.rosco import read_discon

    t_start = time.perf_counter()
    lib = find_libdiscon(args.rosco_dir)
    d0 = read_discon(args.discon)
    n = int(round(args.duration / DT))
    ref, ratio = float(d0["PC_RefSpd"]), float(d0["WE_GearboxRatio"])
    series = {"steps": (*steps_series(ref, ratio, n), 0.0, 11.0)}
    cache = args.out / "series.npz"  # the closed-loop speed series, kept: they are inputs of the comparison
    stored_series = dict(np.load(cache)) if cache.is_file() and not args.regenerate else {}
    for v in (12.0, 16.0):
        key = f"cl{int(v)}"
        if f"{key}/gen_speed" in stored_series and len(stored_series[f"{key}/gen_speed"]) >= n:
            g, r = stored_series[f"{key}/gen_speed"], stored_series[f"{key}/rotor_speed"]
            p0, w0 = float(stored_series[f"{key}/pitch0"]), float(stored_series[f"{key}/wind0"])
        else:
            g, r, p0, w0 = closed_loop_series(args.discon, v, args.duration, seed=1)
        series[key] = (np.asarray(g[:n], float), np.asarray(r[:n], float), p0, w0)
    args.out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(cache, **{f"{k}/{name}": np.asarray(x, np.float32 if np.ndim(x) else float)
                                  for k, (g, r, p0, w0) in series.items() if k != "steps"
                                  for name, x in (("gen_speed", g), ("rotor_speed", r), ("pitch0", p0), ("wind0", w0))})
    rows, stored, core = [], {}, {}
    work = Path(tempfile.mkdtemp(prefix="rosco_compare_"))
    try:
        for name, changes in MODE_SETS.items():
            discon = edit_discon(args.discon, changes, work / name)
            compiled = {sname: run_compiled(lib, discon, g, r, p0, w0) for sname, (g, r, p0, w0) in series.items()}
            names = list(compiled)
            batch = {k: np.stack([np.asarray(compiled[sn][2][k], float) for sn in names], axis=-1)
                     for k in compiled[names[0]][2]}
            pitch_b, aux_b = run_jaxwind(discon, batch)  # one compiled replay for every series
            for j, sname in enumerate(names):
                pitch_c, torque_c, inputs = compiled[sname]
                pitch_j, aux = pitch_b[:, j], {k: v[:, j] for k, v in aux_b.items()}
                diff = np.rad2deg(pitch_j[1:] - pitch_c[1:])
                if name == "core":
                    core[sname] = pitch_c
                from jaxwind.rosco import ROSCOPitch

                ctrl = ROSCOPitch.from_discon(discon)
                above = aux.get("rosco_min_pitch_deg", np.full(len(diff), math.degrees(ctrl.fine_pitch_rad)))
                rows.append({"mode_set": name, "series": sname, "samples": len(diff),
                             "max_abs_diff_deg": float(np.max(np.abs(diff))),
                             "rms_diff_deg": float(np.sqrt(np.mean(diff**2))),
                             "max_abs_torque_diff_nm": float(np.max(np.abs(aux["torque"][1:] - torque_c[1:]))),
                             # ROSCO switches its estimator off (WE_Op = 0) for a sample after its own command
                             # lands below PC_MinPit, even by a rounding residual of 1e-20 rad
                             "compiled_estimator_off_samples": int(np.sum(pitch_c[:-1] < ctrl_min_pitch(discon))),
                             "torque_min_nm": float(torque_c.min()), "torque_max_nm": float(torque_c.max()),
                             "effect_vs_core_deg": float(np.max(np.abs(np.rad2deg(pitch_c - core[sname])))),
                             "pitch_mean_deg": float(np.rad2deg(pitch_c).mean()),
                             "pitch_min_deg": float(np.rad2deg(pitch_c).min()),
                             "pitch_max_deg": float(np.rad2deg(pitch_c).max()),
                             "time_min_pitch_above_fine_s": float(np.sum(above > math.degrees(ctrl.fine_pitch_rad) + 1e-9) * DT)})
                print(f"{name:8s} {sname:6s} max |diff| {rows[-1]['max_abs_diff_deg']:.3g} deg, "
                      f"rms {rows[-1]['rms_diff_deg']:.3g} deg, torque {rows[-1]['max_abs_torque_diff_nm']:.3g} N m",
                      flush=True)
                if sname == "cl12":
                    m = args.reference_samples
                    stored[name] = {**{k: np.asarray(v[:m], np.float32) if np.ndim(v) else v for k, v in inputs.items()},
                                    "pitch": np.asarray(pitch_c[:m], np.float32),
                                    "torque": np.asarray(torque_c[:m], np.float32), "changes": json.dumps(changes)}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    args.out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame(rows)
    table.to_parquet(args.out / "runs.parquet", compression="zstd")
    summary = {"rosco_version": "2.10.6", "library": lib.name, "discon": str(args.discon.relative_to(ROOT))
               if args.discon.is_relative_to(ROOT) else str(args.discon), "dt_s": DT, "duration_s": args.duration,
               "wall_time_s": time.perf_counter() - t_start}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    flat = {}
    for name, v in stored.items():
        for k, a in v.items():
            flat[f"{name}/{k}"] = np.asarray(a)
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **flat)
    print(table.to_string(index=False))
    print(f"wrote {args.out / 'runs.parquet'}, summary.json and {REFERENCE} in {summary['wall_time_s']:.0f} s")


def readme_section(results_dir: Path) -> str:
    """The README's ROSCO agreement text, from ``runs.parquet`` and ``summary.json``."""
    import pandas as pd

    results_dir = Path(results_dir)
    t = pd.read_parquet(results_dir / "runs.parquet")
    s = json.loads((results_dir / "summary.json").read_text())
    worst = t.groupby("mode_set", sort=False).agg(max_abs=("max_abs_diff_deg", "max"), rms=("rms_diff_deg", "max"),
                                                   effect=("effect_vs_core_deg", "max"),
                                                   torque=("max_abs_torque_diff_nm", "max"),
                                                   samples=("samples", "sum")).reset_index()
    lines = [f"Against the compiled ROSCO {s['rosco_version']} controller (`{s['library']}` of the `rosco` wheel, "
             f"driven through its `avrSWAP` interface by `studies/rosco_compare.py`) with the same generator- and "
             f"rotor-speed series ({len(t.series.unique())} series of {s['duration_s']:.0f} s at {s['dt_s']:.2g} s: "
             f"{', '.join(sorted(t.series.unique()))}), jaxwind's `rosco` pitch command of ROSCO's NREL-5MW DISCON "
             f"agrees per mode set to (largest difference over the series, deg):", "",
             "| mode set | largest pitch difference (deg) | largest RMS (deg) | the mode's own effect (deg) | "
             "largest torque difference (N m) | samples |",
             "|---|---|---|---|---|---|"]
    for r in worst.itertuples():
        effect = "-" if r.mode_set == "core" else f"{r.effect:.3g}"
        lines.append(f"| {r.mode_set} | {r.max_abs:.2e} | {r.rms:.2e} | {effect} | {r.torque:.2e} | {r.samples} |")
    bad = (t.max_abs_diff_deg > 1e-3) | (t.max_abs_torque_diff_nm > 0.02)
    ok = not bool(bad.any())
    off = t[bad & (t.compiled_estimator_off_samples > 0)]
    clean = t[~t.index.isin(off.index)]
    if len(off):
        names = ", ".join(f"{r.mode_set}/{r.series}" for r in off.itertuples())
        lines += ["", f"Outside 1e-3 deg or 0.02 N m: {names} ({len(off)} of {len(t)} series). There the compiled controller's "
                      "own command landed below `PC_MinPit` by a rounding residual where the pitch came to rest on the limit "
                      f"({int(off.compiled_estimator_off_samples.sum())} such samples), so its wind-speed estimator "
                      "switched off and restarted (`WE_Op = 0` for a sample: ROSCO compares exactly); jaxwind tolerates "
                      "1e-9 rad there, and the estimates (so the peak-shaving limit and the torque reference) part from then "
                      "on (in these open-loop replays the replayed pitch can drift down to `PC_FinePit`). Every other "
                      f"series is within {clean.max_abs_diff_deg.max():.2e} deg and {clean.max_abs_torque_diff_nm.max():.2e} N m."]
    lines += ["", f"Every series is within 1e-3 deg and 0.02 N m: {'yes' if ok else 'no'} "
                  f"(largest {t.max_abs_diff_deg.max():.2e} deg; the compiled controller returns its command in single "
                  "precision, about 1e-6 deg at these angles and 2e-3 N m at these torques). The torque column is "
                  "ROSCO's torque controller (`VS_ControlMode = 2`, `--torque-law rosco`, `jaxwind.rosco.ROSCOTorque`) "
                  f"against the compiled one (largest {t.max_abs_torque_diff_nm.max():.2e} N m). \"The mode's own effect\" is the largest change of the "
                  "compiled command against the `core` set on the same series: what dropping the mode would cost. "
                  f"Wall time of the study on the shared 2-core machine: {s['wall_time_s']:.0f} s. "
                  "`tests/test_rosco_compare.py` replays the stored 12 m/s series (`tests/data/rosco/reference.npz`) "
                  "without the wheel."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
