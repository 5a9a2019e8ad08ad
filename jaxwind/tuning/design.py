"""What can be tuned: the design values a component declares (``tunable``), their starting values and
the ``[tune]`` table."""

from __future__ import annotations

import dataclasses
from typing import Dict

import numpy as np

from ..study.schema import TuneSpec

TORQUE_PREFIX = "torque."


# --------------------------------------------------------------------------------------------
# What can be tuned
# --------------------------------------------------------------------------------------------
def tunable(component) -> Dict[str, tuple]:
    """The design values ``component`` declares as tunable, ``{field: (low, high)}`` (positive)."""
    return dict(getattr(component, "tunable", None) or {})


def tunable_parameters(controller, torque) -> Dict[str, tuple]:
    """The pitch controller's tunable values and the torque controller's as ``torque.<field>``."""
    out = tunable(controller)
    out.update({TORQUE_PREFIX + k: v for k, v in tunable(torque).items()})
    return out


def _check_parameters(names, controller, torque, source="tune.parameters"):
    avail = tunable_parameters(controller, torque)
    bad = [n for n in names if n not in avail]
    if bad or not names:
        raise ValueError(f"{source}: {bad or names} not tunable for the {getattr(controller, 'name', '?')} "
                         f"controller; allowed: {sorted(avail)}")
    for n in names:
        lo, hi = avail[n]
        v = _get(controller, torque, n)
        if v is None or not (np.ndim(v) == 0 and lo <= float(v) <= hi):
            raise ValueError(f"{source}: the starting value of {n} must be a number within its range "
                             f"[{lo:g}, {hi:g}], got {v!r}")
    return {n: avail[n] for n in names}


def _get(controller, torque, name):
    if name.startswith(TORQUE_PREFIX):
        return getattr(torque, name[len(TORQUE_PREFIX):])
    return getattr(controller, name)


def with_values(controller, torque, values: Dict[str, object]):
    """``(controller, torque)`` with the named design values replaced (``torque.<field>`` for the
    torque controller's)."""
    c = {k: v for k, v in values.items() if not k.startswith(TORQUE_PREFIX)}
    t = {k[len(TORQUE_PREFIX):]: v for k, v in values.items() if k.startswith(TORQUE_PREFIX)}
    return (dataclasses.replace(controller, **c) if c else controller,
            dataclasses.replace(torque, **t) if t else torque)


# --------------------------------------------------------------------------------------------
# The [tune] table
# --------------------------------------------------------------------------------------------
def parse_tune(doc: dict, source="study") -> TuneSpec:
    """The ``[tune]`` table of a parsed study document (the study schema parses it; see
    ``jaxwind.study.schema``)."""
    from ..study.schema import parse_tune_table

    spec = parse_tune_table(doc, source)
    if spec is None:
        raise ValueError(f"{source}: no [tune] table (see docs/how-to/tuning.md)")
    return spec

