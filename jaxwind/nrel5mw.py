"""The NREL 5-MW reference turbine, the turbine ROSCO's NREL-5MW example DISCON is made for.

Parameters from its definition, Jonkman, Butterfield, Musial and Scott, "Definition of a 5-MW
Reference Wind Turbine for Offshore System Development", NREL/TP-500-38060 (2009), and the ElastoDyn
and ServoDyn inputs that ship with ROSCO's NREL-5MW example (``Examples/Test_Cases/NREL-5MW``); the
rotor is ROSCO's ``Cp_Ct_Cq.NREL5MW.txt`` (shipped in ``jaxwind/data``). Values marked [choice]
have no counterpart in the definition and keep the benchmark's (docs/MODEL.md 1.7).
"""

from __future__ import annotations

import math
from importlib import resources

from .aerodynamics import load_rosco_table
from .parameters import (BladeEdgeParams, DrivetrainParams, RotorSamplingParams, GeneratorParams, PitchParams, RangeParams, TowerParams,
                         TurbineParams)

#: The rotor table shipped with the package (ROSCO's ``Cp_Ct_Cq.NREL5MW.txt``).
ROTOR_TABLE = "Cp_Ct_Cq.NREL5MW.txt"

#: Rotor inertia about the shaft, kg m^2: three blades of 11,776,047 kg m^2 about the root, 363,231 kg m
#: first moment and 17,740 kg (Jonkman 2009, Table 2-1) at the 1.5 m hub radius, coned by 2.5 deg,
#: plus the hub's 115,926 kg m^2 (Table 4-1): 3*(I + 2*r*S + r**2*m)*cos(2.5 deg)**2 + J_hub.
ROTOR_INERTIA = 3 * (11_776_047 + 2 * 1.5 * 363_231 + 1.5**2 * 17_740) * math.cos(math.radians(2.5)) ** 2 + 115_926

#: The blades' collective first edge mode in chain form (``jaxwind.blade_modes``), from ElastoDyn's
#: blade file of the NREL-5MW example (``NRELOffshrBsline5MW_Blade.dat``: mass density times AdjBlMs
#: 1.04536, EdgStff, BldEdgSh, BldEdDmp(1) = 0.477465 %) over the 61.5 m span from the 1.5 m hub radius,
#: precone 2.5 deg: per blade M_qq = 1,416.1 kg, K_qq = 67,129 N/m (clamped-root frequency 1.096 Hz;
#: Jonkman 2009 Table 9-1 lists the asymmetric edgewise modes at 1.079-1.090 Hz), M_tq = 125,581 kg m;
#: J_b = 3*M_tq**2/M_qq, K_e = J_b*w_e**2, B_e = 2*zeta*w_e*J_b. With the shaft and generator of
#: Table 5-1 the drivetrain's torsion mode is then 0.630 Hz with the generator held (Table 9-1: 0.6205 Hz)
#: and 1.743 Hz with it free (a rigid rotor: 2.223 Hz). ``tests/test_blade_modes.py`` recomputes them.
BLADE_EDGE = BladeEdgeParams(modal_inertia=33_410_411.0, stiffness=1.583814e9, damping=2.196668e6)

#: The rotor-nacelle's centre of mass downwind of the tower axis, m (ElastoDyn): the hub's 56,780 kg at
#: the apex, 5.0191*cos(5 deg) = 5.000 m upwind; the blades' 3 x 17,740 kg at their centre of mass
#: 20.475 m out from the 1.5 m root radius (Table 2-1), coned 2.5 deg upwind: 5.960 m upwind; the nacelle's
#: 240,000 kg 1.9 m downwind (NacCMxn): (-56,780*5.000 - 53,220*5.960 + 240,000*1.9)/350,000 = -0.4147 m.
TOP_CM_DOWNWIND = (-56_780 * 5.0191 * math.cos(math.radians(5.0))
                   - 53_220 * (5.0191 * math.cos(math.radians(5.0)) + 21.975 * math.sin(math.radians(2.5)))
                   + 240_000 * 1.9) / 350_000

#: Rotational sampling's geometry (ElastoDyn ``NRELOffshrBsline5MW_Onshore_ElastoDyn.dat`` and its
#: tower file; Jonkman 2009 Tables 2-1, 6-1): the tower 6 m across at its base and 3.87 m at its top at
#: 87.6 m; the apex 5.0191 m upwind of the yaw axis along the 5-deg-tilted shaft (5.000 m); a blade
#: below the hub gains sin(5 deg) + sin(2.5 deg) = 0.131 m of clearance per m of span (tilt and
#: precone); shear exponent 0.2 for one-speed winds (IEC 61400-1 normal wind profile); the effective
#: point at 0.7 R [choice].
ROTOR_SAMPLING = RotorSamplingParams(effective_radius_fraction=0.7, shear_exponent=0.2, tower_base_diameter=6.0,
                                     tower_top_diameter=3.87, tower_top_height=87.6,
                                     apex_upwind=5.0191 * math.cos(math.radians(5.0)),
                                     clearance_slope=math.sin(math.radians(5.0)) + math.sin(math.radians(2.5)))


def nrel5mw_params(edge_mode: bool = True, rotational_sampling: bool = True) -> TurbineParams:
    """The NREL 5-MW turbine (onshore, rigid blades) as ``TurbineParams``:

    - rotor: radius 63 m, Cp table of ROSCO (``Cp_Ct_Cq.NREL5MW.txt``), air 1.225 kg/m^3;
    - drivetrain: rotor inertia ``ROTOR_INERTIA`` (3.876e7 kg m^2), generator 534.116 kg m^2 (HSS),
      shaft 8.67637e8 N m/rad and 6.215e6 N m s/rad, gear ratio 97, gearbox efficiency 100 %
      (Table 5-1; ElastoDyn ``GBoxEff``), no friction (none given);
    - generator: 5 MW electrical at 1173.7 rpm = 122.91 rad/s, efficiency 94.4 % (so the rated
      torque is 43,093 N m), maximum torque 47,403 N m = 1.1 x rated, rate 15,000 N m/s (Table 7-1);
      converter bandwidth [choice];
    - tower: first fore-aft mode 0.324 Hz with 1 % damping (Table 6-2, ElastoDyn ``TwrFADmp``), the
      modal mass the rotor-nacelle's 350,000 kg plus a quarter of the tower's 347,460 kg [choice],
      hub height 90 m; its base moment adds the rotor-nacelle's 350,000 kg weight at ``TOP_CM_DOWNWIND``
      moved with the tower top (P-delta);
    - pitch: 0 to 90 deg at 8 deg/s (Table 7-1; ROSCO's ``PC_MinPit``, ``PC_MaxRat``), the actuator's
      dynamics and sensor noise [choice];
    - cut-in 3 m/s, cut-out 25 m/s (Table 1-1);
    - the blades' collective first edge mode coupled with the drivetrain, ``BLADE_EDGE`` (``edge_mode``);
    - rotational sampling, ``ROTOR_SAMPLING`` (``rotational_sampling``): each blade's wind, with shear
      and the tower's influence.

    Both off is the rigid-rotor, rotor-averaged model, registered as ``nrel5mw-rigid``.
    """
    rotor = load_rosco_table(resources.files("jaxwind").joinpath("data", ROTOR_TABLE))
    modal_mass = 350_000.0 + 0.25 * 347_460.0
    f_tower = 0.324
    return TurbineParams(
        rotor_radius=63.0,
        air_density=1.225,
        drivetrain=DrivetrainParams(rotor_inertia=ROTOR_INERTIA, gen_inertia=534.116, shaft_stiffness=8.67637e8,
                                    shaft_damping=6.215e6, rotor_friction=0.0, gen_friction=0.0, gear_ratio=97.0,
                                    efficiency=1.0),
        generator=GeneratorParams(rated_power=5.0e6, rated_gen_speed=1173.7 * math.pi / 30.0, efficiency=0.944,
                                  torque_max_factor=1.1, torque_rate_max=15_000.0),
        tower=TowerParams(mass=modal_mass, damping=2 * 0.01 * modal_mass * 2 * math.pi * f_tower,
                          stiffness=modal_mass * (2 * math.pi * f_tower) ** 2, hub_height=90.0,
                          top_mass=350_000.0, top_cm_downwind=TOP_CM_DOWNWIND),
        pitch=PitchParams(min_deg=0.0, max_deg=90.0, rate_max_deg=8.0),
        limits=RangeParams(cut_in_wind_speed=3.0, cut_out_wind_speed=25.0),
        rotor=rotor,
        blade_edge=BLADE_EDGE if edge_mode else None,
        rotor_sampling=ROTOR_SAMPLING if rotational_sampling else None,
    )


def nrel5mw_rigid_params() -> TurbineParams:
    """``nrel5mw_params`` with a rigid rotor and one rotor-effective wind: the two-mass drivetrain,
    no blade edge mode, no rotational sampling."""
    return nrel5mw_params(edge_mode=False, rotational_sampling=False)


__all__ = ["nrel5mw_params", "nrel5mw_rigid_params", "BLADE_EDGE", "ROTOR_SAMPLING", "ROTOR_INERTIA", "ROTOR_TABLE"]
