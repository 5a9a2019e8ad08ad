"""What a run ran, for the record of its folder (``metrics.json`` of ``simulate``, ``study.json`` of a
study): the turbine (a registered name, or a file with its sha256, and every parameter that differs
from the registered default), the wind source (a file with its sha256, or the generator and its
seed), jaxwind's version and git commit, the numerical packages' versions and the CPU or device."""

from __future__ import annotations

import hashlib
import platform
import subprocess
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from ._version import __version__

#: The packages whose versions are recorded (those that change a run's numbers or its files).
PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "pandas", "pyarrow", "optax", "fatpack", "numba")


def sha256(path) -> str:
    """The sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_record(path) -> dict:
    """``{"file": absolute path, "sha256": ...}`` of an input file."""
    p = Path(path)
    return {"file": str(p.resolve()), "sha256": sha256(p)}


def _value(v):
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


def parameter_differences(params, base) -> dict:
    """``{dotted name: value}`` of every parameter of ``params`` that differs from ``base`` (the rotor
    as ``"rotor"``: its kind and, for a table, its size)."""
    from .aerodynamics import TableRotor
    from .parameters import PARAM_UNITS, param_value

    out = {}
    for name in PARAM_UNITS:
        try:
            a, b = np.asarray(param_value(params, name), float), np.asarray(param_value(base, name), float)
        except (AttributeError, TypeError, ValueError):
            continue
        if a.shape != b.shape or not np.array_equal(a, b, equal_nan=True):  # None (absent) reads as nan
            out[name] = _value(a)
    ra, rb = params.rotor, base.rotor
    if type(ra) is not type(rb) or not _same_tree(ra, rb):
        out["rotor"] = (f"table {len(ra.tsr)} tip-speed ratios x {len(ra.pitch_deg)} pitch angles"
                        if isinstance(ra, TableRotor) else type(ra).__name__)
    return out


def _same_tree(a, b) -> bool:
    from ._pytree import fingerprint

    try:
        return fingerprint(a) == fingerprint(b)
    except Exception:
        return False


def turbine_record(source: Optional[str], params, base_dir=None, rotor_table=None) -> dict:
    """The turbine of a run: ``source`` a registered name or a turbine file (None: the benchmark),
    ``params`` what ran; ``differs`` every parameter that differs from the registered default it
    starts from (a file's: the benchmark; ``rotor_table`` a rotor file that replaced the rotor)."""
    from . import registry

    name = "benchmark" if source is None else str(source)
    if name in registry.turbine_names():
        rec = {"name": name}
        base_name = name
    else:
        path = Path(name)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        rec = file_record(path)
        base_name = "benchmark"
    rec["base"] = base_name
    if rotor_table is not None:
        rec["rotor_table"] = file_record(rotor_table)
    rec["differs"] = parameter_differences(params, registry.turbine(base_name))
    return rec


def git_commit(path=None) -> Optional[str]:
    """The commit of the git checkout that holds jaxwind's source (``+dirty`` with changes to its
    tracked files), or None outside a checkout or without git."""
    root = Path(path) if path is not None else Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    return commit + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def package_versions() -> dict:
    """The installed versions of ``PACKAGES`` (those installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def software_record() -> dict:
    """jaxwind's version and commit, the packages' versions, Python, the platform, the CPU and the
    JAX devices."""
    import os

    import jax

    try:
        devices = [str(d) for d in jax.devices()]
        backend = jax.default_backend()
    except Exception as exc:  # no backend: say so rather than fail a run's record
        devices, backend = [], f"unavailable ({type(exc).__name__})"
    return {"jaxwind": {"version": __version__, "commit": git_commit()}, "packages": package_versions(),
            "python": platform.python_version(), "platform": platform.platform(),
            "cpu": {"model": _cpu_model(), "machine": platform.machine(), "cores": os.cpu_count()},
            "jax": {"backend": backend, "devices": devices, "x64": bool(jax.config.jax_enable_x64)},
            "argv": list(sys.argv)}


def simulate_wind_record(args) -> dict:
    """The wind source of ``jaxwind simulate``'s options: the file with its sha256, or the generator,
    its settings and the seed."""
    if getattr(args, "wind_file", None) is not None:
        return {**file_record(args.wind_file), "interp": args.wind_interp}
    v0 = 18.0 if args.wind_speed is None else float(args.wind_speed)
    if args.turbulence != "off" or args.ti is not None:
        return {"generator": "turbulent_wind", "model": args.wind_model, "mean_speed": v0,
                "turbulence": None if args.ti is not None else args.turbulence, "ti": args.ti,
                "rotor_average": bool(args.rotor_average), "seed": int(args.seed)}
    return {"generator": "constant", "wind_speed": v0}


def study_record(study) -> dict:
    """The provenance of a study's run folder: its turbine (the base with its fixed parameters, and
    the randomised ones by distribution), its wind source (the model and the seed; the per-row means,
    classes and seeds are in ``inputs.parquet``) and the software."""
    params = study.turbine_params()
    if params is None:
        from . import registry

        params = registry.turbine("benchmark")
    turbine = turbine_record(study.turbine_base, params)
    if study.turbine_inputs:
        turbine["randomised"] = {k: repr(d) for k, d in study.turbine_inputs.items()}
    wind = {"generator": study.wind_model, "seed": int(study.seed), "rotor_average": bool(study.rotor_average),
            "per_row": "wind_speed, turbulence, ti and wind_seed of inputs.parquet"}
    if study.wind_folder:
        files = sorted(p for p in Path(study.wind_folder).iterdir() if p.is_file())
        h = hashlib.sha256()
        for f in files:
            h.update(f.name.encode() + b"\0" + sha256(f).encode())
        wind.update({"folder": str(Path(study.wind_folder).resolve()), "files": len(files),
                     "sha256_of_files": h.hexdigest()})
    return {"turbine": turbine, "wind": wind, **software_record()}
