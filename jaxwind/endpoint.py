"""The one failure endpoint of every study (``metrics.FailureEndpoint`` says what the engine records):
a run fails at the first of a flag, an over-speed above the study's threshold, or, in full load, the
speed held below 90 % of rated for more than 60 s. ``failure_endpoint`` adds it to a table of runs; the
study runner calls it on every chunk, ``jaxwind.analysis`` re-exports it."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .regions import OPERATING_REGIONS, operating_region

#: The region in which a speed held low counts as a failure (the pitch loop should hold rated speed).
FULL_LOAD_REGION = OPERATING_REGIONS[-1][0]
#: The causes of ``failure_endpoint``, in the order a tie is resolved.
ENDPOINT_CAUSES = ("flag", "over-speed", "held below rated")


def failure_endpoint(df: pd.DataFrame, duration_s: float, regions=OPERATING_REGIONS,
                     column: str = "wind_speed", low_speed_region: str = FULL_LOAD_REGION) -> pd.DataFrame:
    """``df`` with the failure endpoint of every run (``metrics.FailureEndpoint``): ``failed`` (bool),
    ``failure_time_s`` (s, the first of the endpoint's events; NaN when none), ``failure_cause``
    (``ENDPOINT_CAUSES``, or ``""``) and ``observed_s`` (the time followed: the failure time, else the
    horizon ``duration_s``, the censoring time of ``survival_curve``).

    The events: a flag (``flag_time_s`` of a flagged run), an over-speed above the threshold
    (``overspeed_time_s``, recorded by the engine at the study's ``thresholds.max_overspeed``) and,
    only for runs whose mean wind lies in ``low_speed_region`` (full load by default), the speed held
    below 90 % of rated for more than 60 s (``low_speed_time_s``). The table must carry those columns
    (the engine writes them since the endpoint was introduced)."""
    missing = [c for c in ("flag_time_s", "overspeed_time_s", "low_speed_time_s") if c not in df]
    if missing:
        raise ValueError(f"the runs lack the endpoint's time columns {missing}: rerun them with a jaxwind that "
                         "records the failure endpoint (metrics.FailureEndpoint)")
    out = df.copy()
    flag_t = np.where(_flags_only(df), df["flag_time_s"].to_numpy(float), np.nan)
    over_t = df["overspeed_time_s"].to_numpy(float)
    in_region = operating_region(df[column].to_numpy(float), regions) == low_speed_region
    slow_t = np.where(in_region, df["low_speed_time_s"].to_numpy(float), np.nan)
    times = np.stack([flag_t, over_t, slow_t])  # rows in the order of ENDPOINT_CAUSES
    any_event = np.isfinite(times).any(axis=0)
    first = np.where(any_event, np.nanmin(np.where(np.isfinite(times), times, np.inf), axis=0), np.nan)
    which = np.argmin(np.where(np.isfinite(times), times, np.inf), axis=0)
    out["failed"] = any_event
    out["failure_time_s"] = first
    out["failure_cause"] = np.where(any_event, np.asarray(ENDPOINT_CAUSES, object)[which], "")
    out["observed_s"] = np.where(any_event, first, float(duration_s))
    return out


def _flags_only(frame):
    return frame["flagged"].astype(bool).to_numpy() if "flagged" in frame else np.zeros(len(frame), bool)
