"""Helpers shared by the study scripts (run them as ``python studies/<name>.py``)."""

from __future__ import annotations

import numpy as np


def markdown_table(df, floatfmt: str = ".4g") -> str:
    """A pandas DataFrame as a GitHub Markdown table (no extra dependency)."""

    def cell(v):
        if isinstance(v, (bool, np.bool_)):
            return str(bool(v))
        if isinstance(v, (float, np.floating)):
            return format(float(v), floatfmt) if np.isfinite(v) else str(float(v))
        return str(v)

    head = "| " + " | ".join(map(str, df.columns)) + " |"
    sep = "|" + "|".join("---" for _ in df.columns) + "|"
    rows = ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([head, sep] + rows)


def write_runs(df, path, columns=None):
    """A study's per-run table as compressed Parquet (``studies/results/<study>/runs.parquet``): one
    row per run; float64 columns stored as float32 (enough for every figure the README quotes),
    integer and boolean columns kept, object columns as strings. ``columns`` keeps only those present."""
    import pandas as pd
    from pathlib import Path

    if columns is not None:
        df = df[[c for c in columns if c in df.columns]]
    out = {}
    for c in df.columns:
        s = df[c]
        if pd.api.types.is_float_dtype(s):
            out[c] = s.astype("float32")
        elif pd.api.types.is_bool_dtype(s) or pd.api.types.is_integer_dtype(s):
            out[c] = s
        else:
            out[c] = s.astype(str)
    table = pd.DataFrame(out).reset_index(drop=True)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".parquet.tmp")
    table.to_parquet(tmp, compression="zstd", index=False)
    tmp.replace(path)
    return table


def fmt(x, digits: int = 3) -> str:
    """A number with ``digits`` significant digits, thousands separated for large integers."""
    import math

    x = float(x)
    if not math.isfinite(x):
        return str(x)
    if x != 0 and abs(x) >= 10 ** digits and float(x).is_integer():
        return f"{int(x):,}"
    s = f"{x:.{digits}g}"
    if "e" in s:
        m, e = s.split("e")
        return f"{m}e{int(e)}"
    return s
