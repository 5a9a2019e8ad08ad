"""jaxwind's NREL-5MW turbine with the ``rosco`` controller against OpenFAST on ROSCO's NREL-5MW test case.

OpenFAST (ElastoDyn with all of the test case's degrees of freedom except yaw, AeroDyn BEM with the case's
settings, InflowWind, ServoDyn with ROSCO's compiled ``libdiscon.so`` and the shipped ``DISCON.IN``) runs
ROSCO's onshore NREL-5MW case (``Examples/Test_Cases/NREL-5MW``) in these winds:

- ``ntmVV_sN``: IEC 61400-1 ed. 3 class B normal turbulence (TurbSim ``IECKAI``, Kaimal, ``NTM``), a
  31x31 grid of 145 m x 145 m around the hub at 90 m with the tower points below it (``WrADTWR``: AeroDyn's
  tower nodes reach the ground), power-law shear 0.2, 0.05 s, periodic (``UsableTime
  = ALL``, so InflowWind's hub sees the field's time 0 at t = 0 as jaxwind does), at mean hub speeds 8,
  13 and 18 m/s, two TurbSim seeds each (InflowWind ``WindType = 3``);
- ``steady13``: steady uniform 13 m/s (``WindType = 1``, no shear);
- ``step12_14``: uniform 12 m/s stepping to 14 m/s at t = 100 s (``WindType = 2``, a 0.01 s ramp).

Every run is 660 s; the last 600 s are compared. jaxwind runs the same cases the way a user would,
the Python equivalent of

    jaxwind simulate --turbine nrel5mw --controller rosco --torque-law rosco --discon DISCON.IN \\
        --wind-file CASE.bts --duration 660 --dtype float64 --out ...

(``jaxwind_case``: ``registry.turbine``, ``rosco.rosco_controller``, ``rosco.ROSCOTorque.from_discon``,
the wind of ``case_wind``, ``simulate``; sensor noise on, seed 0, as the command line), for each model of
``JAXWIND_MODELS``: ``nrel5mw`` (the blade edge mode and rotational sampling: the blades sample the
field, ``wind.turbsim_field_wind``) and ``nrel5mw-rigid`` (the rigid rotor on the field's rotor average,
``openfast.bts_rotor_average``). Where the ``.bts`` is not at hand (``--cases-dir`` not given) the field
stored with the references (below) is used, its points outside the rotor disk filled from the nearest
stored one (``filled_field``); its rotor average matches the ``.bts``'s to about 0.001 m/s (int16 counts
of 0.05 m/s, 0.1 s).

Outputs (``studies/results/openfast_compare/``):

- ``reference/``: the OpenFAST runs, one ``CASE.npz`` each (the compared channels of the last 600 s at
  0.05 s, OpenFAST's names and units, each as int16 counts over its range; ``meta``: JSON with the OpenFAST and ROSCO commits,
  the CPU time of the run and the case), ``CASE_wind.npz`` for each turbulent case (the u component of
  the TurbSim field at the grid points inside the rotor disk of radius 63 m, 0.1 s, int16 counts of
  0.05 m/s, delta-coded along time and LZMA-compressed (``pack``), with its grid: ``read_stored_field``), ``cases.json`` (the
  cases, the TurbSim settings and every change made to the shipped input files) and the DISCON.IN and
  Cp_Ct_Cq file the runs used;
- ``runs.csv``: one row per case and model (``openfast``, ``jaxwind``): means and standard deviations of
  generator speed, power, pitch, rotor thrust and tower-base fore-aft moment; DELs (``n_eq`` = 600
  cycles over the 600 s) of the tower-base fore-aft moment and the low-speed shaft torque (m = 4) and of
  the blade-root flap moment (m = 10, OpenFAST only), by ``jaxwind.loads.damage_equivalent_load`` and by
  pCrunch's ``FatigueParams.compute_del`` (100 rainflow bins; ``del_check`` is the largest relative
  difference); the frequency of the drivetrain peak (largest Welch PSD in 1.4-2.6 Hz) of the generator
  speed and of the shaft torque; the 3P prominence (PSD at 3x the mean rotor frequency over the median
  PSD in 0.7-1.3 x 3P without +-0.1 x 3P around it) of the tower-base moment and the generator speed;
- ``summary.csv``: jaxwind/OpenFAST ratios per case;
- ``figures/CASE.png``: time series (100 s) and spectra overlaid.

Regenerate the references (OpenFAST and ROSCO built from source; nothing else needed). ROSCO's test case
is written for OpenFAST 4.x (ROSCO's ``environment.yml`` pins ``openfast=4.1``): OpenFAST 5.0's readers
refuse it (``ConvTol``, ``NRotors``, the AeroDyn/ElastoDyn/ServoDyn changes of its ``api_change``), so
OpenFAST is v4.1.2; TurbSim (same input format) may come from any tree. TurbSim factors a 961x961
coherence matrix per frequency: with Debian's reference LAPACK a field takes half an hour, with
OpenBLAS (``apt-get install libopenblas0-pthread``, picked up through the alternatives) about 2 minutes.

    apt-get install gfortran liblapack-dev libblas-dev libopenblas0-pthread cmake
    # ROSCO's controller (the commit of the references: cases.json)
    git clone <ROSCO> /work/of/rosco
    cmake -S /work/of/rosco/rosco/controller -B /work/of/build-rosco -DCMAKE_BUILD_TYPE=Release
    make -C /work/of/build-rosco -j2                      # -> /work/of/build-rosco/libdiscon.so
    # OpenFAST v4.1.2 (openfast) and TurbSim
    git clone <OpenFAST> /work/of/openfast-v4 && git -C /work/of/openfast-v4 checkout v4.1.2
    cmake -S /work/of/openfast-v4 -B /work/of/build-of4 -DCMAKE_BUILD_TYPE=Release -DDOUBLE_PRECISION=OFF \
        -DBUILD_TESTING=OFF
    make -C /work/of/build-of4 -j2 openfast turbsim
    python studies/openfast_compare.py --run-openfast \
        --openfast-bin /work/of/build-of4/glue-codes/openfast/openfast --openfast-src /work/of/openfast-v4 \
        --turbsim-bin /work/of/build-of4/modules/turbsim/turbsim --turbsim-src /work/of/openfast-v4 \
        --libdiscon /work/of/build-rosco/libdiscon.so --rosco-dir /work/of/rosco --cases-dir /work/of/cases

(two OpenFAST runs at a time, ``--jobs``; ``--store-only`` stores runs that finished in ``--cases-dir``
without running them). The stored references: OpenFAST v4.1.2 (02847314), TurbSim of OpenFAST's tree
at 2895884 (v5.0.0; its banner reads ``v5.0.0-dirty``, and so does the v4.1.2 binary's, whose version
string was taken from the clone's HEAD before it was moved to the tag), ROSCO v2.10.3 (fc11f43), single
precision, on 2 shared cores. Stored so far: ``ntm08_s1``, ``ntm13_s1``, ``ntm18_s1``, ``steady13``,
``step12_14``; the second seeds (``ntm08_s2``, ``ntm13_s2``, ``ntm18_s2``) are defined but not yet run
(``--run-openfast --cases ntm08_s2 ntm13_s2 ntm18_s2``, about 5 CPU-min of OpenFAST and 2 of TurbSim each). Without ``--run-openfast`` the script reads the stored
references and reruns only the jaxwind side (``python studies/openfast_compare.py``), rewriting
``runs.csv``, ``summary.csv`` and the figures; ``--cases NAME ...`` picks cases, and
``jaxwind_case(case, **model_options)`` is the one function of the jaxwind side.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import lzma
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "openfast_compare"
REFERENCE = RESULTS / "reference"
TEST_CASE = Path("Examples") / "Test_Cases" / "NREL-5MW"

DURATION_S = 660.0
WINDOW_S = 600.0  # the last 600 s are compared
DT_OUT = 0.05
WIND_DT = 0.1  # the stored field's time step
WIND_RESOLUTION = 0.05  # m/s per int16 count of the stored field
ROTOR_RADIUS_M = 63.0
N_EQ = 600.0  # equivalent cycles of the DELs over the window

#: the cases: name -> definition (turbulent: mean hub speed and TurbSim seed)
CASES = {}
for _v in (8, 13, 18):
    for _k, _seed in enumerate((1501, 2602)):
        CASES[f"ntm{_v:02d}_s{_k + 1}"] = {"kind": "turbulent", "wind_speed": float(_v), "seed": _seed}
CASES["steady13"] = {"kind": "steady", "wind_speed": 13.0}
CASES["step12_14"] = {"kind": "step", "wind_speed": 12.0, "step_to": 14.0, "step_time_s": 100.0, "ramp_s": 0.01}

#: TurbSim's settings of the turbulent cases (URef and RandSeed1 per case)
TURBSIM = {"NumGrid_Z": 31, "NumGrid_Y": 31, "TimeStep": 0.05, "AnalysisTime": 670, "UsableTime": '"ALL"',
           "HubHt": 90, "GridHeight": 145, "GridWidth": 145, "TurbModel": '"IECKAI"', "IECstandard": '"1-ED3"',
           "IECturbc": '"B"', "IEC_WindType": '"NTM"', "WindProfileType": '"PL"', "RefHt": 90, "PLExp": 0.2,
           "RandSeed2": '"RanLux"', "ScaleIEC": 0}

#: initial rotor speed (rpm) and pitch (deg) by mean wind (NREL-5MW steady states), to shorten the transient
INITIAL = {8.0: (9.16, 0.0), 12.0: (12.1, 3.8), 13.0: (12.1, 6.6), 18.0: (12.1, 14.9)}

#: OpenFAST output channels by module (ElastoDyn's RotTorq is LSShftTq/LSShftMxa: one output)
OUTLISTS = {
    "ElastoDyn": ["BldPitch1", "Azimuth", "RotSpeed", "GenSpeed", "RotThrust", "RotTorq", "TwrBsMyt", "TwrBsMxt",
                  "TwrBsFxt", "TTDspFA", "TTDspSS", "RootMyc1", "RootMxc1", "OoPDefl1", "IPDefl1"],
    "ServoDyn": ["GenPwr", "GenTq", "BlPitchC1"],
    "AeroDyn": ["RtVAvgxh", "RtAeroFxh", "RtAeroMxh", "RtTSR"],
    "InflowWind": ["Wind1VelX"],
}
STORED = ["Wind1VelX", "RtVAvgxh", "GenSpeed", "RotSpeed", "GenPwr", "GenTq", "BldPitch1", "BlPitchC1", "RotThrust",
          "RotTorq", "RtAeroMxh", "RtAeroFxh", "TwrBsMyt", "TwrBsMxt", "TwrBsFxt", "TTDspFA", "TTDspSS", "RootMyc1",
          "RootMxc1", "OoPDefl1", "IPDefl1", "Azimuth"]

#: compared quantities: name -> (OpenFAST channel, factor to the unit, jaxwind channel, factor to the unit)
QUANTITIES = {
    "wind": ("Wind1VelX", 1.0, "wind_speed", 1.0),  # OpenFAST: hub point; jaxwind: the rotor average it uses
    "gen_speed_rpm": ("GenSpeed", 1.0, "gen_speed", 30.0 / math.pi),
    "power_kw": ("GenPwr", 1.0, "gen_power", 1e-3),
    "pitch_deg": ("BldPitch1", 1.0, "pitch_deg", 1.0),
    "thrust_kn": ("RotThrust", 1.0, "thrust", 1e-3),
    "tower_fa_knm": ("TwrBsMyt", 1.0, "tower_base_moment", 1e-3),
    "shaft_torque_knm": ("RotTorq", 1.0, "shaft_torque", 1e-3),
    "root_flap_knm": ("RootMyc1", 1.0, None, None),
    "tower_top_fa_m": ("TTDspFA", 1.0, "tower_position", 1.0),
    "rotor_speed_rpm": ("RotSpeed", 1.0, "rotor_speed", 30.0 / math.pi),
}
DELS = {"tower_fa": ("tower_fa_knm", 4.0), "shaft": ("shaft_torque_knm", 4.0), "root_flap": ("root_flap_knm", 10.0)}
DRIVETRAIN_BAND_HZ = (1.4, 2.6)
NPERSEG = 4096  # Welch segments of 204.8 s at 0.05 s


# --------------------------------------------------------------------------------------------
# Input files of the OpenFAST cases
# --------------------------------------------------------------------------------------------
def set_values(text: str, changes: dict, src: str = "") -> str:
    """``text`` (an OpenFAST input file: ``value  Name  - description`` lines) with the values of
    ``changes`` (``{Name: value}``, the value written as given) replaced; every name must be found."""
    out, seen = [], set()
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1] in changes and parts[1] not in seen:
            name = parts[1]
            rest = line.split(None, 2)[2] if len(parts) > 2 else ""
            line = f"{changes[name]!s:>12}   {name} {rest}"
            seen.add(name)
        out.append(line)
    missing = sorted(set(changes) - seen)
    if missing:
        raise ValueError(f"{src}: no entries {missing}")
    return "\n".join(out) + "\n"


def set_outlist(text: str, names, src: str = "") -> str:
    """``text`` with the channels between its ``OutList`` line and the next ``END`` line replaced by ``names``."""
    lines = text.splitlines()
    start = next((i for i, s in enumerate(lines) if "OutList" in s.split()[:2]), None)
    if start is None:
        raise ValueError(f"{src}: no OutList")
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("END"))
    return "\n".join(lines[: start + 1] + [f'"{n}"' for n in names] + lines[end:]) + "\n"


def case_changes(name: str, case: dict, libdiscon: str) -> dict:
    """Every change made to the shipped test case's files for ``case``: ``{file: {"values": {...},
    "outlist": [...]}}`` (what ``cases.json`` records)."""
    v0 = case["wind_speed"]
    rpm, pitch = INITIAL[v0]
    inflow = {"WindType": {"turbulent": 3, "steady": 1, "step": 2}[case["kind"]]}
    if case["kind"] == "turbulent":
        inflow["FileName_BTS"] = f'"{name}.bts"'
    elif case["kind"] == "steady":
        inflow.update({"HWindSpeed": v0, "PLexp": 0})
    else:
        inflow.update({"Filename_Uni": '"step.uni"', "RefHt_Uni": 90})
    return {
        "NREL-5MW.fst": {"values": {"Echo": "False", "TMax": DURATION_S, "DT_Out": DT_OUT, "OutFileFmt": 1,
                                    "OutFmt": '"ES15.7E2"', "SttsTime": 60}},
        "NRELOffshrBsline5MW_Onshore_ElastoDyn.dat": {
            "values": {"YawDOF": "False", "RotSpeed": rpm, "BlPitch(1)": pitch, "BlPitch(2)": pitch,
                       "BlPitch(3)": pitch}, "outlist": OUTLISTS["ElastoDyn"]},
        "NRELOffshrBsline5MW_Onshore_ServoDyn.dat": {"values": {"DLL_FileName": f'"{libdiscon}"'},
                                                     "outlist": OUTLISTS["ServoDyn"]},
        "NRELOffshrBsline5MW_Onshore_AeroDyn15.dat": {"outlist": OUTLISTS["AeroDyn"]},
        "NRELOffshrBsline5MW_InflowWind.dat": {"values": inflow, "outlist": OUTLISTS["InflowWind"]},
    }


def step_uniform_text(case: dict) -> str:
    """InflowWind's uniform wind file (``WindType = 2``) of a step case."""
    t1, r = case["step_time_s"], case["ramp_s"]
    rows = [(0.0, case["wind_speed"]), (t1, case["wind_speed"]), (t1 + r, case["step_to"]),
            (DURATION_S + 100.0, case["step_to"])]
    head = ["! uniform wind: a step", "! Time  Wind  Wind  Vert.  Horiz.  Vert.  LinV  Gust",
            "! (s)  Speed  Dir  Speed  Shear  Shear  Shear  Speed"]
    return "\n".join(head + [f"{t:.4f} {v:.4f} 0 0 0 0 0 0" for t, v in rows]) + "\n"


def step_times_speeds(case: dict):
    t1, r = case["step_time_s"], case["ramp_s"]
    return (np.array([0.0, t1, t1 + r, DURATION_S + 100.0]),
            np.array([case["wind_speed"], case["wind_speed"], case["step_to"], case["step_to"]]))


def turbsim_text(name: str, case: dict) -> str:
    """TurbSim's input file of a turbulent case."""
    s = dict(TURBSIM, URef=case["wind_speed"], RandSeed1=case["seed"])
    false = "False"
    rows = [
        "---------TurbSim v2.00.* Input File------------------------",
        f"jaxwind studies/openfast_compare.py: {name}",
        "---------Runtime Options-----------------------------------",
        f"{false:<14}Echo", f"{s['RandSeed1']:<14}RandSeed1", f"{s['RandSeed2']:<14}RandSeed2",
        f"{false:<14}WrBHHTP", f"{false:<14}WrFHHTP", f"{false:<14}WrADHH", f"{'True':<14}WrADFF",
        f"{false:<14}WrBLFF", f"{'True':<14}WrADTWR", f"{false:<14}WrHAWCFF", f"{false:<14}WrFMTFF",
        f"{false:<14}WrACT", f"{s['ScaleIEC']:<14}ScaleIEC",
        "", "--------Turbine/Model Specifications-----------------------",
        *(f"{s[k]!s:<14}{k}" for k in ("NumGrid_Z", "NumGrid_Y", "TimeStep", "AnalysisTime", "UsableTime",
                                        "HubHt", "GridHeight", "GridWidth")),
        f"{0:<14}VFlowAng", f"{0:<14}HFlowAng",
        "", "--------Meteorological Boundary Conditions-------------------",
        f"{s['TurbModel']:<14}TurbModel", f"{'unused':<14}UserFile", f"{s['IECstandard']:<14}IECstandard",
        f"{s['IECturbc']:<14}IECturbc", f"{s['IEC_WindType']:<14}IEC_WindType", f"{'default':<14}ETMc",
        f"{s['WindProfileType']:<14}WindProfileType", f"{'unused':<14}ProfileFile", f"{s['RefHt']:<14}RefHt",
        f"{s['URef']:<14}URef", f"{'default':<14}ZJetMax", f"{s['PLExp']:<14}PLExp", f"{'default':<14}Z0",
        "", "--------Non-IEC Meteorological Boundary Conditions------------",
        f"{'default':<14}Latitude", f"{0.05:<14}RICH_NO", f"{'default':<14}UStar", f"{'default':<14}ZI",
        f"{'default':<14}PC_UW", f"{'default':<14}PC_UV", f"{'default':<14}PC_VW",
        "", "--------Spatial Coherence Parameters----------------------------",
        *(f"{'default':<14}{k}" for k in ("SCMod1", "SCMod2", "SCMod3", "InCDec1", "InCDec2", "InCDec3", "CohExp")),
        "", "--------Coherent Turbulence Scaling Parameters-------------------",
        f"{'.':<14}CTEventPath", f"{'random':<14}CTEventFile", f"{'true':<14}Randomize", f"{1:<14}DistScl",
        f"{0.5:<14}CTLy", f"{0.5:<14}CTLz", f"{30:<14}CTStartTime",
        "", "==================================================",
    ]
    return "\n".join(rows) + "\n"


def prepare_case(name: str, case: dict, rosco_dir: Path, cases_dir: Path, libdiscon: Path) -> Path:
    """The OpenFAST case folder ``cases_dir/name``: the shipped test case with ``case_changes``."""
    src = Path(rosco_dir) / TEST_CASE
    dst = Path(cases_dir) / name
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    for fname, change in case_changes(name, case, str(Path(libdiscon).resolve())).items():
        p = dst / fname
        text = p.read_text(encoding="latin-1")
        if "values" in change:
            text = set_values(text, change["values"], str(p))
        if "outlist" in change:
            text = set_outlist(text, change["outlist"], str(p))
        p.write_text(text, encoding="latin-1")
    if case["kind"] == "step":
        (dst / "step.uni").write_text(step_uniform_text(case))
    if case["kind"] == "turbulent":
        bts = Path(cases_dir) / "turbsim" / f"{name}.bts"
        os.symlink(bts.resolve(), dst / f"{name}.bts")
    return dst


def run_timed(cmd, cwd, log: Path):
    """Run ``cmd`` in ``cwd`` (output to ``log``); returns (wall s, CPU s of the child)."""
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")  # two runs share the cores
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd} in {cwd} failed ({proc.returncode}); see {log}:\n"
                           + "\n".join(log.read_text(errors="replace").splitlines()[-15:]))
    return time.perf_counter() - t0, usage.ru_utime + usage.ru_stime


def _logged_seconds(log: str, what: str) -> float:
    """A time that OpenFAST's log reports (``Total CPU Time:  4.912 minutes``) in seconds."""
    value, unit = log.split(what)[1].split()[:2]
    return float(value) * {"seconds": 1.0, "minutes": 60.0, "hours": 3600.0}[unit.rstrip(".")]


def read_out(path: Path):
    """An OpenFAST text ``.out`` file -> ``(names, units, data)``."""
    lines = Path(path).read_text(errors="replace").splitlines()
    i = next(k for k, s in enumerate(lines) if s.split()[:1] == ["Time"])
    names, units = lines[i].split(), [u.strip("()") for u in lines[i + 1].split()]
    data = np.array([[float(x) for x in s.split()] for s in lines[i + 2:] if s.strip()])
    return names, units, data


def git_commit(repo: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def git_describe(repo: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(repo), "describe", "--tags"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def openfast_version(binary: Path) -> str:
    try:
        out = subprocess.run([str(binary), "-v"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    keep = [s.strip() for s in out.splitlines() if s.strip().startswith(("OpenFAST-", "TurbSim-"))]
    return "; ".join(dict.fromkeys(keep)) or "unknown"


# --------------------------------------------------------------------------------------------
# Stored references
# --------------------------------------------------------------------------------------------
def pack(q) -> np.ndarray:
    """Integer counts ``q`` (nt, k) -> LZMA-compressed bytes (uint8): the differences along time as int32,
    split into their four byte planes (what LZMA compresses best)."""
    d = np.diff(np.asarray(q, dtype=np.int64), axis=0, prepend=0)
    if np.abs(d).max(initial=0) >= 2**31:
        raise ValueError("pack: a step beyond int32")
    planes = np.ascontiguousarray(np.ascontiguousarray(d, dtype="<i4").view(np.uint8).reshape(-1, 4).T)
    return np.frombuffer(lzma.compress(planes.tobytes(), preset=9 | lzma.PRESET_EXTREME), dtype=np.uint8)


def unpack(blob, shape) -> np.ndarray:
    """``pack``'s inverse: the int64 counts of shape ``shape``."""
    raw = np.frombuffer(lzma.decompress(np.asarray(blob, dtype=np.uint8).tobytes()), dtype=np.uint8)
    d = np.ascontiguousarray(raw.reshape(4, -1).T).view("<i4").reshape(tuple(int(s) for s in shape))
    return np.cumsum(d.astype(np.int64), axis=0)


def store_field(path: Path, field, radius_m: float = ROTOR_RADIUS_M, dt: float = WIND_DT):
    """Write the u component of a TurbSim field at its grid points inside the rotor disk, every ``dt``,
    as int16 counts of ``WIND_RESOLUTION`` m/s (``pack``)."""
    step = int(round(dt / (field.time_s[1] - field.time_s[0])))
    y, z, zh = field.y_m, field.z_m, field.hub_height_m
    inside = (y[:, None] ** 2 + (z[None, :] - zh) ** 2) <= radius_m * radius_m * (1 + 1e-9)
    iy, iz = np.nonzero(inside)
    u = field.u_m_s[::step][:, iy, iz]
    q = np.round(u / WIND_RESOLUTION).astype(np.int64)
    if np.abs(q).max() > 32767:
        raise ValueError("stored field: a speed beyond int16")
    np.savez(path, u_packed=pack(q), shape=np.array(u.shape), iy=iy.astype(np.int16), iz=iz.astype(np.int16),
             y_m=y, z_m=z, dt=dt, resolution=WIND_RESOLUTION, hub_height_m=zh, hub_speed_m_s=field.hub_speed_m_s,
             periodic=field.periodic, radius_m=radius_m)


def read_stored_field(path: Path):
    """The stored field as a ``jaxwind.openfast.TurbSimField`` (NaN outside the stored rotor disk):
    ``bts_rotor_average`` and ``bts_hub_wind`` read it as they read the ``.bts``."""
    from jaxwind.openfast import TurbSimField

    with np.load(path) as z:
        shape = tuple(int(s) for s in z["shape"])
        u_disk = unpack(z["u_packed"], shape) * float(z["resolution"])
        y, zz = z["y_m"], z["z_m"]
        u = np.full((shape[0], y.size, zz.size), np.nan)
        u[:, z["iy"], z["iz"]] = u_disk
        return TurbSimField(time_s=np.round(np.arange(shape[0]) * float(z["dt"]), 8), y_m=y, z_m=zz, u_m_s=u,
                            hub_height_m=float(z["hub_height_m"]), hub_speed_m_s=float(z["hub_speed_m_s"]),
                            periodic=bool(z["periodic"]))


def store_reference(path: Path, names, units, data, meta: dict):
    """The last ``WINDOW_S`` of the ``STORED`` channels every ``DT_OUT``, each as int16 counts over its
    range (``lo + scale * count``, as OpenFAST's compressed binary output stores them; ``pack``), with
    ``meta`` (JSON)."""
    t = data[:, names.index("Time")]
    keep = (t >= DURATION_S - WINDOW_S - 1e-6) & (t < DURATION_S - 1e-6)
    step = int(round(DT_OUT / (t[1] - t[0])))
    rows = np.nonzero(keep)[0][::step]
    x = np.column_stack([data[rows, names.index(n)] for n in STORED])
    lo, hi = x.min(axis=0), x.max(axis=0)
    scale = np.where(hi > lo, (hi - lo) / 65000.0, 1.0)
    q = np.round((x - lo) / scale).astype(np.int64) - 32500
    meta = dict(meta, channels=STORED, units={n: units[names.index(n)] for n in STORED}, t0=float(t[rows[0]]),
                dt=DT_OUT, n=int(rows.size))
    np.savez(path, meta=np.array(json.dumps(meta)), packed=pack(q), lo=lo, scale=scale)


def read_reference(name: str, folder=None):
    """``(meta, {channel: float64 array}, time_s)`` of a stored OpenFAST run (in ``REFERENCE``)."""
    with np.load(Path(folder if folder is not None else REFERENCE) / f"{name}.npz") as z:
        meta = json.loads(str(z["meta"]))
        q = unpack(z["packed"], (meta["n"], len(meta["channels"])))
        x = z["lo"] + z["scale"] * (q + 32500)
    chans = {n: x[:, k] for k, n in enumerate(meta["channels"])}
    return meta, chans, meta["t0"] + DT_OUT * np.arange(meta["n"])


# --------------------------------------------------------------------------------------------
# The jaxwind side
# --------------------------------------------------------------------------------------------
def case_wind(name: str, case: dict, cases_dir=None, radius_m: float = ROTOR_RADIUS_M, sampling: bool = False):
    """jaxwind's wind of a case and where it came from: a turbulent case's ``.bts`` (as ``--wind-file
    CASE.bts``) or else the stored field; for a turbine with rotational sampling (``sampling``) the
    field's sector winds (``jaxwind.FieldWind``), else its rotor average."""
    import jaxwind as jw
    from jaxwind.openfast import bts_rotor_average
    from jaxwind.wind import TimeSeriesWind, field_sector_winds

    if case["kind"] == "steady":
        return jw.ConstantWind(case["wind_speed"]), "steady"
    if case["kind"] == "step":
        t, v = step_times_speeds(case)
        return TimeSeriesWind(t, v), "step"
    bts = None if cases_dir is None else Path(cases_dir) / "turbsim" / f"{name}.bts"
    if sampling:  # the blades sample the field, as `--wind-file CASE.bts` does for such a turbine
        if bts is not None and bts.is_file():
            return jw.turbsim_field_wind(bts, radius_m), "bts"
        field = filled_field(read_stored_field(REFERENCE / f"{name}_wind.npz"))
        return jw.FieldWind(field.time_s, field_sector_winds(field, radius_m, source=name)), "stored"
    if bts is not None and bts.is_file():
        return jw.load_wind_file(bts, rotor_radius_m=radius_m), "bts"
    field = read_stored_field(REFERENCE / f"{name}_wind.npz")
    return TimeSeriesWind(field.time_s, bts_rotor_average(field, radius_m, name)), "stored"


def filled_field(field):
    """The stored field with each grid point outside the stored rotor disk (NaN) given the u of the
    nearest stored point, so that the blades' bilinear samples near the tip read the disk's edge."""
    u = np.asarray(field.u_m_s, float)
    known = ~np.isnan(u[0])
    if known.all():
        return field
    ky, kz = np.nonzero(known)
    uy, uz = np.nonzero(~known)
    d = (field.y_m[uy][:, None] - field.y_m[ky][None, :]) ** 2 + (field.z_m[uz][:, None] - field.z_m[kz][None, :]) ** 2
    near = np.argmin(d, axis=1)
    u = u.copy()
    u[:, uy, uz] = u[:, ky[near], kz[near]]
    return field._replace(u_m_s=u)


def jaxwind_case(case, *, cases_dir=None, discon=None, seed: int = 0, noise: bool = True, dt: float = 0.01,
                 duration_s: float = DURATION_S, turbine: str = "nrel5mw", **model_options):
    """Run one case through jaxwind as ``jaxwind simulate --turbine nrel5mw --controller rosco
    --torque-law rosco --discon DISCON.IN --wind-file CASE.bts`` does (float64; the channels every
    0.05 s); ``case`` is a name of ``CASES``. Returns ``(trajectory DataFrame, info dict)``.
    ``model_options``: reserved for later model options (rotational sampling, edge mode); none is
    known yet, and an unknown one is refused."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxwind as jw
    from jaxwind.registry import turbine as registered_turbine
    from jaxwind.rosco import ROSCOTorque, rosco_controller

    if model_options:
        raise TypeError(f"jaxwind_case: unknown model options {sorted(model_options)}")
    name = case
    spec = CASES[name]
    discon = Path(discon) if discon is not None else REFERENCE / "DISCON.IN"
    params = registered_turbine(turbine)
    wind, source = case_wind(name, spec, cases_dir, float(params.rotor_radius), params.rotor_sampling is not None)
    torque = ROSCOTorque.from_discon(discon)
    controller = rosco_controller(discon, {}, params=params, ignore_modes=[])
    config = jw.SimConfig(duration_s=duration_s, dt=dt, control_dt=max(0.01, dt), record_every_s=DT_OUT,
                          eval_start_s=duration_s - WINDOW_S if duration_s > WINDOW_S else 0.0, noise=noise,
                          dtype="float64")
    t0 = time.perf_counter()
    result = jw.simulate(controller, wind, torque=torque, params=params, faults=jw.paper_faults("none"),
                         config=config, key=seed)
    wall = time.perf_counter() - t0
    return result.trajectory(0), {"wind_source": source, "wall_s": wall}


# --------------------------------------------------------------------------------------------
# Figures of merit
# --------------------------------------------------------------------------------------------
def dels(series, m: float):
    """DEL of ``series`` with ``N_EQ`` cycles: jaxwind's (exact ranges) and pCrunch's (100 bins)."""
    from pCrunch import FatigueParams

    from jaxwind.loads import damage_equivalent_load

    ours = damage_equivalent_load(series, m, N_EQ)
    theirs = float(FatigueParams(slope=m, S_intercept=1.0).compute_del(np.asarray(series, float), N_EQ,
                                                                        rainflow_bins=100))
    return ours, theirs


def psd(series, fs: float = 1.0 / DT_OUT):
    from scipy.signal import welch

    return welch(np.asarray(series, float) - np.mean(series), fs=fs, nperseg=min(NPERSEG, len(series)))


def peak_frequency(series, band=DRIVETRAIN_BAND_HZ):
    f, p = psd(series)
    sel = (f >= band[0]) & (f <= band[1])
    return float(f[sel][np.argmax(p[sel])])


def prominence(series, f0: float):
    """PSD at ``f0`` (the largest bin within +-2 %) over the median PSD in 0.7-1.3 ``f0`` outside +-0.1 ``f0``."""
    f, p = psd(series)
    near = np.abs(f - f0) <= 0.02 * f0 + (f[1] - f[0]) / 2
    ring = (np.abs(f - f0) >= 0.1 * f0) & (np.abs(f - f0) <= 0.3 * f0)
    return float(p[near].max() / np.median(p[ring]))


def figures_of_merit(series: dict):
    """The row of ``runs.csv`` of one model: ``series`` maps the ``QUANTITIES`` to arrays (or None)."""
    row = {}
    for q, s in series.items():
        row[f"{q}_mean"] = float(np.mean(s)) if s is not None else np.nan
        row[f"{q}_std"] = float(np.std(s)) if s is not None else np.nan
    checks = []
    for label, (q, m) in DELS.items():
        s = series.get(q)
        if s is None:
            row[f"del_{label}_m{m:g}"] = row[f"del_{label}_m{m:g}_pcrunch"] = np.nan
            continue
        ours, theirs = dels(s, m)
        row[f"del_{label}_m{m:g}"], row[f"del_{label}_m{m:g}_pcrunch"] = ours, theirs
        checks.append(abs(theirs / ours - 1.0) if ours > 0 else 0.0)
    row["del_check"] = max(checks) if checks else np.nan
    f3p = 3.0 * float(np.mean(series["rotor_speed_rpm"])) / 60.0
    row["f_3p_hz"] = f3p
    row["drivetrain_peak_gen_speed_hz"] = peak_frequency(series["gen_speed_rpm"])
    row["drivetrain_peak_shaft_hz"] = peak_frequency(series["shaft_torque_knm"])
    row["prominence_3p_tower_fa"] = prominence(series["tower_fa_knm"], f3p)
    row["prominence_3p_gen_speed"] = prominence(series["gen_speed_rpm"], f3p)
    return row


def openfast_series(chans: dict) -> dict:
    return {q: chans[of] * f for q, (of, f, _, _) in QUANTITIES.items()}


def jaxwind_series(df) -> dict:
    t = df["time_s"].to_numpy()
    keep = (t >= DURATION_S - WINDOW_S - 1e-6) & (t < DURATION_S - 1e-6)
    return {q: (None if jw is None else df[jw].to_numpy()[keep] * f) for q, (_, _, jw, f) in QUANTITIES.items()}, \
        t[keep]


#: The jaxwind models compared, by their row label: the registered NREL 5-MW model (blade edge mode,
#: rotational sampling) and the rigid, rotor-averaged one it replaced.
JAXWIND_MODELS = {"jaxwind": "nrel5mw", "jaxwind-rigid": "nrel5mw-rigid"}

RATIOS = ["gen_speed_rpm_mean", "gen_speed_rpm_std", "power_kw_mean", "power_kw_std", "pitch_deg_mean", "pitch_deg_std",
          "thrust_kn_mean", "thrust_kn_std",
          "tower_fa_knm_mean", "tower_fa_knm_std", "del_tower_fa_m4", "del_shaft_m4", "shaft_torque_knm_std",
          "drivetrain_peak_gen_speed_hz", "prominence_3p_tower_fa", "prominence_3p_gen_speed"]


def summarize(runs):
    """``summary.csv``'s rows: per case the jaxwind/OpenFAST ratio of each of ``RATIOS`` and both
    models' drivetrain peaks."""
    import pandas as pd

    rows = []
    for name, g in runs.groupby("case", sort=False):
        of = g[g.model == "openfast"].iloc[0]
        for model in [m for m in JAXWIND_MODELS if m in set(g.model)]:
            jw = g[g.model == model].iloc[0]
            row = {"case": name, "model": model}
            for k in RATIOS:
                row[f"{k}_ratio"] = float(jw[k] / of[k]) if of[k] != 0 else np.nan
            row["drivetrain_peak_openfast_hz"] = float(of["drivetrain_peak_gen_speed_hz"])
            row["drivetrain_peak_jaxwind_hz"] = float(jw["drivetrain_peak_gen_speed_hz"])
            rows.append(row)
    return pd.DataFrame(rows)


def figure(name, of_t, of_series, jaxwind_series_by_model: dict, path: Path):
    """Time series (100 s) and spectra of OpenFAST and of each jaxwind model (``{label: (t, series)}``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = [("wind", "wind (m/s)"), ("gen_speed_rpm", "generator speed (rpm)"), ("pitch_deg", "pitch (deg)"),
          ("power_kw", "power (kW)"), ("tower_fa_knm", "tower-base FA moment (kN m)"),
          ("shaft_torque_knm", "LSS torque (kN m)")]
    fig, axes = plt.subplots(len(qs), 2, figsize=(13, 14))
    t1 = DURATION_S - WINDOW_S + (40.0 if CASES[name]["kind"] == "step" else 200.0)
    for (q, label), (a, b) in zip(qs, axes):
        for t, s, lab in [(of_t, of_series, "OpenFAST")] + [(tt, ss, f"{m} ({JAXWIND_MODELS[m]})")
                                                           for m, (tt, ss) in jaxwind_series_by_model.items()]:
            sel = (t >= t1) & (t <= t1 + 100.0)
            a.plot(t[sel], s[q][sel], lw=0.8, label=lab)
            if q != "wind":
                f, p = psd(s[q])
                b.loglog(f[1:], p[1:], lw=0.8, label=lab)
        a.set_ylabel(label)
        b.set_ylabel(f"PSD of {label.split(' (')[0]}")
    axes[0, 0].legend()
    axes[1, 1].legend()
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("frequency (Hz)")
    axes[0, 1].axis("off")
    fig.suptitle(f"{name}: OpenFAST (wind: hub point) and jaxwind (wind: the rotor's effective wind)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# OpenFAST runs
# --------------------------------------------------------------------------------------------
def run_openfast_cases(names, args):
    """TurbSim, then OpenFAST (``args.jobs`` at a time) for ``names``; stores the references."""
    from jaxwind.openfast import read_turbsim_bts

    cases_dir = Path(args.cases_dir)
    (cases_dir / "turbsim").mkdir(parents=True, exist_ok=True)
    REFERENCE.mkdir(parents=True, exist_ok=True)
    rosco_dir = Path(args.rosco_dir)
    shutil.copy(rosco_dir / TEST_CASE / "DISCON.IN", REFERENCE / "DISCON.IN")
    shutil.copy(rosco_dir / TEST_CASE / "Cp_Ct_Cq.NREL5MW.txt", REFERENCE / "Cp_Ct_Cq.NREL5MW.txt")
    src = Path(args.openfast_src) if args.openfast_src is not None else Path(args.openfast_bin).resolve().parents[3] / "openfast"
    software = {"openfast_version": git_describe(src), "openfast_commit": git_commit(src),
                "openfast_banner": openfast_version(args.openfast_bin), "turbsim_banner": openfast_version(args.turbsim_bin),
                "rosco_version": git_describe(rosco_dir), "rosco_commit": git_commit(rosco_dir)}
    if args.turbsim_src is not None:
        software["turbsim_commit"] = git_commit(args.turbsim_src)

    def turbsim(name):
        inp = cases_dir / "turbsim" / f"{name}.inp"
        text = turbsim_text(name, CASES[name])
        if inp.is_file() and inp.read_text() == text and inp.with_suffix(".bts").is_file():
            wall = cpu = 0.0  # this field was generated before with the same input
        else:
            inp.write_text(text)
            wall, cpu = run_timed([str(Path(args.turbsim_bin).resolve()), inp.name], inp.parent,
                                  inp.with_suffix(".log"))
        print(f"turbsim {name}: {wall:.0f} s wall, {cpu:.0f} CPU-s", flush=True)

    def openfast(name):
        folder = cases_dir / name
        if args.store_only:  # a run finished before: its CPU time as OpenFAST's log reports it
            log = (folder / "openfast.log").read_text(errors="replace")
            if "OpenFAST terminated normally" not in log:
                raise RuntimeError(f"{folder}: OpenFAST has not finished there")
            cpu, wall = (_logged_seconds(log, what) for what in ("Total CPU Time:", "Total Real Time:"))
        else:
            if CASES[name]["kind"] == "turbulent":
                turbsim(name)
            folder = prepare_case(name, CASES[name], rosco_dir, cases_dir, Path(args.libdiscon))
            wall, cpu = run_timed([str(Path(args.openfast_bin).resolve()), "NREL-5MW.fst"], folder,
                                  folder / "openfast.log")
        if CASES[name]["kind"] == "turbulent":
            store_field(REFERENCE / f"{name}_wind.npz", read_turbsim_bts(cases_dir / "turbsim" / f"{name}.bts"))
        names_, units, data = read_out(folder / "NREL-5MW.out")
        meta = dict(software, case=name, definition=CASES[name], cpu_s=cpu, wall_s=wall)
        store_reference(REFERENCE / f"{name}.npz", names_, units, data, meta)
        print(f"openfast {name}: {wall:.0f} s wall, {cpu:.0f} CPU-s", flush=True)
        return cpu

    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:  # each task: its field, then OpenFAST
        list(pool.map(openfast, sorted(names, key=lambda n: CASES[n]["kind"] == "turbulent")))
    defs = {"cases": CASES, "turbsim": TURBSIM, "duration_s": DURATION_S, "window_s": WINDOW_S, "dt_out": DT_OUT,
            "test_case": f"ROSCO {TEST_CASE.as_posix()}", **software,
            "changes": {n: case_changes(n, CASES[n], "<libdiscon.so>") for n in CASES},
            "step_uniform_file": step_uniform_text(CASES["step12_14"]),
            "turbsim_input_example": turbsim_text("ntm13_s1", CASES["ntm13_s1"]),
            "stored_wind": {"dt_s": WIND_DT, "resolution_m_s": WIND_RESOLUTION, "radius_m": ROTOR_RADIUS_M},
            "stored_cases": [n for n in CASES if (REFERENCE / f"{n}.npz").is_file()],
            "openfast_dt_s": "0.00625 (the test case's DT, unchanged)",
            "jaxwind_command": "jaxwind simulate --turbine nrel5mw --controller rosco --torque-law rosco --discon "
                               "DISCON.IN --wind-file CASE.bts --duration 660 --dtype float64 (noise on, seed 0)"}
    old = REFERENCE / "cases.json"
    (old).write_text(json.dumps(defs, indent=1) + "\n")


# --------------------------------------------------------------------------------------------
def compare(names, cases_dir=None, figures=True, **model_options):
    """Rerun jaxwind on ``names`` against the stored references; returns ``(runs, summary)`` frames."""
    import pandas as pd

    rows = []
    for name in names:
        meta, chans, of_t = read_reference(name)
        of_s = openfast_series(chans)
        row = {"case": name, "model": "openfast", **figures_of_merit(of_s),
               "cpu_s": meta.get("cpu_s"), "wall_s": meta.get("wall_s"), "wind_source": "openfast"}
        rows.append(row)
        series = {}
        for model, turbine in JAXWIND_MODELS.items():
            df, info = jaxwind_case(name, cases_dir=cases_dir, turbine=turbine, **model_options)
            jw_s, jw_t = jaxwind_series(df)
            series[model] = (jw_t, jw_s)
            rows.append({"case": name, "model": model, **figures_of_merit(jw_s),
                         "cpu_s": np.nan, "wall_s": info["wall_s"], "wind_source": info["wind_source"]})
            print(f"{name}: {model}: tower DEL {rows[-1]['del_tower_fa_m4'] / row['del_tower_fa_m4']:.3f}"
                  f" of OpenFAST's, shaft DEL {rows[-1]['del_shaft_m4'] / row['del_shaft_m4']:.3f}", flush=True)
        if figures:
            figure(name, of_t, of_s, series, RESULTS / "figures" / f"{name}.png")
    runs = pd.DataFrame(rows)
    return runs, summarize(runs)


#: The targets of issue 35 on the turbulent cases: (summary column, what, largest allowed |ratio - 1|).
TARGETS = [("del_tower_fa_m4_ratio", "tower-base fore-aft DEL (m = 4)", 0.15),
           ("del_shaft_m4_ratio", "low-speed shaft torque DEL (m = 4)", 0.15),
           ("gen_speed_rpm_std_ratio", "generator speed std", 0.10),
           ("power_kw_std_ratio", "power std", 0.10),
           ("thrust_kn_std_ratio", "thrust std", 0.10),
           ("tower_fa_knm_std_ratio", "tower-base moment std", 0.10),
           ("drivetrain_peak_gen_speed_hz_ratio", "drivetrain peak frequency", 0.05)]


def readme_section(results_dir: Path) -> str:
    """The comparison's table and target check (``docs/results/openfast-compare.md``), from
    ``summary.csv`` and ``runs.csv``."""
    import pandas as pd

    summary = pd.read_csv(Path(results_dir) / "summary.csv")
    runs = pd.read_csv(Path(results_dir) / "runs.csv")
    cases = list(dict.fromkeys(summary.case))
    turbulent = [c for c in cases if CASES[c]["kind"] == "turbulent"]
    of_cpu = runs.loc[runs.model == "openfast", "cpu_s"].dropna()
    lines = [f"`python studies/openfast_compare.py` (stored OpenFAST references of {len(cases)} cases: "
             f"{', '.join(cases)}; OpenFAST {len(of_cpu) and f'{of_cpu.min():.0f}-{of_cpu.max():.0f}'} CPU-s per "
             "660-s run). jaxwind/OpenFAST over the last 600 s, float64; `jaxwind` is `--turbine nrel5mw` (blade edge "
             "mode, rotational sampling: the blades sample the TurbSim field), `jaxwind-rigid` is `--turbine "
             "nrel5mw-rigid` (rigid rotor, the field's rotor average):", "",
             "| case | model | gen speed std | power std | thrust std | tower moment std | tower DEL | shaft DEL | "
             "drivetrain peak (OpenFAST / jaxwind, Hz) | 3P prominence, tower |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary.itertuples():
        lines.append(f"| {r.case} | {r.model} | {r.gen_speed_rpm_std_ratio:.2f} | {r.power_kw_std_ratio:.2f} | "
                     f"{r.thrust_kn_std_ratio:.2f} | {r.tower_fa_knm_std_ratio:.2f} | {r.del_tower_fa_m4_ratio:.2f} | "
                     f"{r.del_shaft_m4_ratio:.2f} | {r.drivetrain_peak_openfast_hz:.2f} / {r.drivetrain_peak_jaxwind_hz:.2f} | "
                     f"{r.prominence_3p_tower_fa_ratio:.2f} |")
    lines += ["", f"The targets on the turbulent cases ({', '.join(turbulent)}), for `jaxwind` (`--turbine nrel5mw`):", ""]
    sub = summary[(summary.model == "jaxwind") & summary.case.isin(turbulent)]
    for col, what, tol in TARGETS:
        v = sub[col].to_numpy(float)
        ok = np.abs(v - 1.0) <= tol
        lines.append(f"- {what} within {tol:.0%}: {'met' if ok.all() else 'not met'} (within it in {int(ok.sum())} of "
                     f"{len(v)} cases; ratios {', '.join(f'{x:.2f}' for x in v)})")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run-openfast", action="store_true", help="regenerate the references (needs the binaries)")
    p.add_argument("--openfast-bin", type=Path)
    p.add_argument("--openfast-src", type=Path, default=None, help="OpenFAST's source checkout (for its commit)")
    p.add_argument("--turbsim-bin", type=Path)
    p.add_argument("--turbsim-src", type=Path, default=None, help="TurbSim's source checkout (for its commit)")
    p.add_argument("--libdiscon", type=Path)
    p.add_argument("--rosco-dir", type=Path, help="ROSCO's source checkout (its NREL-5MW test case)")
    p.add_argument("--cases-dir", type=Path, default=None,
                   help="folder of the raw runs (TurbSim fields under turbsim/); jaxwind reads the .bts there")
    p.add_argument("--cases", nargs="*", default=None, help=f"cases (default all: {', '.join(CASES)})")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--store-only", action="store_true",
                   help="with --run-openfast: store the finished runs under --cases-dir without running them")
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    names = args.cases or [n for n in CASES if (REFERENCE / f"{n}.npz").is_file() or args.run_openfast]
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        p.error(f"unknown cases {unknown}")
    if args.run_openfast:
        missing = [f for f in ("openfast_bin", "turbsim_bin", "libdiscon", "rosco_dir", "cases_dir")
                   if getattr(args, f) is None]
        if missing:
            p.error(f"--run-openfast needs --{', --'.join(m.replace('_', '-') for m in missing)}")
        run_openfast_cases(names, args)
    runs, summary = compare(names, args.cases_dir, figures=not args.no_figures)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.cases:  # a subset: replace its rows in the stored tables
        import pandas as pd

        old = RESULTS / "runs.csv"
        if old.is_file():
            prev = pd.read_csv(old)
            runs = pd.concat([prev[~prev.case.isin(names)], runs]).reset_index(drop=True)
            order = [n for n in CASES if n in set(runs.case)]
            runs = runs.set_index("case").loc[order].reset_index()
            summary = summarize(runs)
    runs.to_csv(RESULTS / "runs.csv", index=False, float_format="%.8g")
    summary.to_csv(RESULTS / "summary.csv", index=False, float_format="%.6g")
    with np.printoptions(precision=3):
        print(summary.to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
