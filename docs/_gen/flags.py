"""The flag codes and the per-turbine criteria, generated from ``jaxwind.metrics`` (a docs generator
of ``studies/readme.py``: docs/concepts/failure-flags.md)."""

from __future__ import annotations


def docs_section() -> str:
    from jaxwind.metrics import CRITERIA_KEYS, FLAG_REASONS

    out = ["The flag codes (`jaxwind.metrics.FLAG_REASONS`; a run's `flag_code`, its first cause):", "",
           "| `flag_code` | cause |", "|---:|---|"]
    out += [f"| {code} | {' '.join(text.split())} |" for code, text in sorted(FLAG_REASONS.items())]
    out += ["", "The figures that are NaN for a flagged run (`jaxwind.metrics.CRITERIA_KEYS`): "
            + ", ".join(f"`{k}`" for k in CRITERIA_KEYS) + "."]
    return "\n".join(out)
