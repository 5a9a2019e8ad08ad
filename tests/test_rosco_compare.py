"""jaxwind's ``rosco`` pitch command against a reference series recorded from the compiled ROSCO
2.10.6 controller (``libdiscon.so``) by ``studies/rosco_compare.py``: the same inputs replayed
(``jaxwind.rosco.replay``), per mode set. Needs no ROSCO installation."""

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxwind.rosco import ROSCOPitch, replay
from jaxwind.rosco import ROSCOTorque

jax.config.update("jax_enable_x64", True)

DATA = Path(__file__).parent / "data" / "rosco"
REFERENCE = DATA / "reference.npz"
DT = float(np.float32(0.01))


def _discon(tmp_path: Path, changes: dict) -> Path:
    src = DATA / "NREL-5MW" / "DISCON.IN"
    changes = dict(changes)
    lines = []
    for line in src.read_text(encoding="latin-1").splitlines():
        if "!" in line and not line.lstrip().startswith("!"):
            rest = line.split("!", 1)[1]
            if rest.split() and rest.split()[0] in changes:
                line = f"{changes.pop(rest.split()[0])!s:<20}! {rest}"
        lines.append(line)
    assert not changes
    shutil.copy(src.parent / "Cp_Ct_Cq.NREL5MW.txt", tmp_path / "Cp_Ct_Cq.NREL5MW.txt")
    path = tmp_path / "DISCON.IN"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


def _sets():
    with np.load(REFERENCE) as z:
        return sorted({k.split("/")[0] for k in z.files})


def test_the_reference_covers_every_mode_set():
    assert set(_sets()) == {"core", "ss", "ps", "notch", "pa", "minpit", "shipped"}


@pytest.mark.parametrize("mode_set", ["core", "ss", "ps", "notch", "pa", "minpit", "shipped"])
def test_pitch_command_equals_the_compiled_controller(tmp_path, mode_set):
    with np.load(REFERENCE) as z:
        r = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(mode_set + "/")}
    changes = json.loads(str(r["changes"]))
    path = _discon(tmp_path, changes)
    ctrl = ROSCOPitch.from_discon(path)
    pitch, aux = replay(ctrl, r["gen_speed"].astype(float), r["rotor_speed"].astype(float),
                        r["gen_torque"].astype(float), r["gen_power"].astype(float), wind_speed0=float(r["wind0"]),
                        pitch0_rad=float(r["pitch0"]), torque0=float(r["torque0"]), power0=float(r["power0"]), dt=DT,
                        torque_controller=ROSCOTorque.from_discon(path))
    compiled = r["pitch"].astype(float)
    diff = np.rad2deg(np.abs(pitch[1:] - compiled[1:]))
    # the compiled command is single precision (about 1e-6 deg here); the claim is 1e-3 deg
    assert diff.max() < 1e-5, f"{mode_set}: largest difference {diff.max():.3g} deg at sample {diff.argmax() + 1}"
    # and the series exercises the loop: the pitch moves by degrees
    assert np.ptp(np.rad2deg(compiled)) > 1.0
    # ROSCO's torque controller (VS_ControlMode = 2) of the same file: single precision, 2e-3 N m at 4e4 N m
    torque = r["torque"].astype(float)
    # up to where ROSCO's own command lands a rounding residual (< 1e-9 rad) below PC_MinPit: its estimator
    # then restarts for a sample (an exact comparison), jaxwind's does not (README, "ROSCO")
    low = float(np.float32(ctrl.fine_pitch_rad if ctrl.min_pitch_rad is None else ctrl.min_pitch_rad))  # as stored
    residual = np.nonzero((compiled[:-1] < low) & (compiled[:-1] > low - 1e-9))[0]
    end = residual[0] + 1 if residual.size else len(torque)
    assert end > 500
    assert np.max(np.abs(aux["torque"][1:end] - torque[1:end])) < 0.02
    assert np.ptp(torque) > 1e3


def test_the_first_demand_is_saturated_as_at_roscos_first_call(tmp_path):
    # recorded from the compiled ROSCO 2.10.6 (libdiscon.so of the rosco wheel, studies/rosco_compare.py's
    # run_compiled) on ROSCO's NREL-5MW DISCON, 200 samples from 1 % above rated generator speed: ROSCO's
    # first call returns VS_RtTq saturated to the constant-power torque at that speed, 407 N m below it
    # (the start-up difference of MHK_RM1's torque in issue 36, whose series began above rated)
    with np.load(DATA / "first_call.npz") as z:
        r = {k: z[k] for k in z.files}
    path = _discon(tmp_path, {})
    torque_ctrl = ROSCOTorque.from_discon(path)
    _, aux = replay(ROSCOPitch.from_discon(path), r["gen_speed"].astype(float), r["rotor_speed"].astype(float),
                    r["gen_torque"].astype(float), r["gen_power"].astype(float), wind_speed0=float(r["wind0"]),
                    pitch0_rad=float(r["pitch0"]), torque0=float(r["torque0"]), power0=float(r["power0"]), dt=DT,
                    torque_controller=torque_ctrl)
    compiled = r["torque"].astype(float)
    assert float(r["torque0"]) - compiled[0] > 400.0
    assert np.max(np.abs(aux["torque"] - compiled)) < 0.02  # from sample 0 on
    assert aux["torque"][0] == pytest.approx(float(torque_ctrl.first_call_torque(float(r["torque0"]),
                                                                                 float(r["gen_speed"][0]))))
