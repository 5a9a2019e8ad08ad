"""The sample table: one row per sampled turbine, one column per input, design value and randomised
turbine parameter, drawn once (plain random, Latin hypercube or scrambled Sobol) from the study's
seed, so that every controller runs on the same rows (common random numbers)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .schema import INPUTS, TURBINE_PREFIX, Study


def unit_samples(study: Study, n_dims: int) -> np.ndarray:
    """``(samples, n_dims)`` uniforms in [0, 1) by the study's sampling plan."""
    n = study.samples
    rng = np.random.default_rng(study.seed)
    if n_dims == 0:
        return np.zeros((n, 0))
    if study.sampling == "random":
        return rng.random((n, n_dims))
    if study.sampling == "lhs":
        # one stratum per sample and dimension, strata shuffled independently per dimension
        return (np.argsort(rng.random((n_dims, n)), axis=1).T + rng.random((n, n_dims))) / n
    from scipy.stats import qmc

    return qmc.Sobol(d=n_dims, scramble=True, seed=study.seed).random(n)


def sample_inputs(study: Study) -> pd.DataFrame:
    """The sample table of ``study``: ``sample``, every input of ``INPUTS`` (its default where the study
    leaves it), the design values and the ``turbine.*`` parameters the study names."""
    random_keys = study.randomised
    u = unit_samples(study, len(random_keys))
    col = {k: u[:, i] for i, k in enumerate(random_keys)}
    zeros = np.zeros(study.samples)
    table = {"sample": np.arange(study.samples)}
    for k, (default, *_rest) in INPUTS.items():
        d = study.inputs.get(k)
        if d is None:
            table[k] = np.full(study.samples, default if default is not None else np.nan,
                               dtype=object if isinstance(default, str) else float)
        else:
            table[k] = d.sample(col.get(k, zeros))
    for k, d in study.design.items():
        table[k] = d.sample(col.get(k, zeros))
    for k, d in study.turbine_inputs.items():
        table[TURBINE_PREFIX + k] = d.sample(col.get(TURBINE_PREFIX + k, zeros))
    df = pd.DataFrame(table)
    if df["wind_seed"].isna().all():
        df["wind_seed"] = df["sample"]
    df["wind_seed"] = df["wind_seed"].astype(np.int64)
    return df
