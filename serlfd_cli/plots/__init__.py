"""Figures and tables from tracked runs: learning curves, the results table, self-explanations.

Plain functions for ``serlfd plot curves|diagnostics|table|explain``; imported lazily so that
importing the package (and the CLI) does not pull in matplotlib or MLflow.

- ``load_histories(tracking_uri, experiments=None, profile=None, include_running=False)``
  (``plots.data``): per-episode metrics of every tracked seed as one DataFrame.
- ``plot_curves(df, minmax=False, smooth=1)``, ``save_figure(fig, out_stem)`` (``plots.curves``).
- ``plot_diagnostics(df, smooth=20)`` (``plots.diagnostics``): the SE-Net diagnostics of one
  (domain, agent) over episodes, one colour per group of runs (label).
- ``results_table(df)``, ``write_table(table, out_stem)``, ``paper_final_scores()`` (``plots.table``).
- ``plot_explanation(record, max_steps=8)`` (``plots.explain``) draws an explanation record
  (``load_explanation(path)`` and ``save_explanation(path, ...)`` are its file format's, in
  ``serlfd_cli.tracking.explanations``).
- ``curves_command``, ``diagnostics_command``, ``table_command``, ``explain_command``
  (``plots.commands``): the typer command functions of ``serlfd plot curves|diagnostics|table|explain``
  (files, then MLflow artifacts).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "load_histories": "data",
    "HISTORY_COLUMNS": "data",
    "plot_curves": "curves",
    "save_figure": "curves",
    "plot_diagnostics": "diagnostics",
    "results_table": "table",
    "write_table": "table",
    "paper_final_scores": "table",
    "plot_explanation": "explain",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
