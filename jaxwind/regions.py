"""Operating regions of a wind turbine by the run's mean wind (the regimes of a study differ, so its
figures are compared per region; ``jaxwind.analysis`` and the failure endpoint use them)."""

from __future__ import annotations

import numpy as np

#: Operating regions by the run's mean wind speed (m/s), ``(label, low, high)`` with ``low <= V < high``:
#: below rated (the pitch loop idle at its lower limit, the torque law in region 1; rated wind
#: 11.3 m/s, docs/MODEL.md 1.4), near rated (the switch between the laws and the tower mode's
#: weakest damping, 11-15 m/s) and full load (pitch control). The regimes differ, so pooled
#: figures mix unlike things [choice, issue 21].
OPERATING_REGIONS = (("below rated (< 11 m/s)", 0.0, 11.0), ("near rated (11-15 m/s)", 11.0, 15.0),
                     ("full load (>= 15 m/s)", 15.0, np.inf))


def operating_region(wind_speed, regions=OPERATING_REGIONS) -> np.ndarray:
    """The label of the operating region (``regions``, default ``OPERATING_REGIONS``) of each mean
    wind speed (m/s); ``""`` for a speed outside every region or not finite."""
    v = np.asarray(wind_speed, float)
    out = np.full(v.shape, "", dtype=object)
    for label, lo, hi in regions:
        out[(v >= lo) & (v < hi)] = label
    return out
