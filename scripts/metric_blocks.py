"""Means of tracked metrics over blocks of episodes, one table per run: how a run's curves move.

    python scripts/metric_blocks.py 'results/runs/pacman_sql_*' --keys q,alpha,length,success

Each run folder's ``run.json`` names its MLflow run; the store is the results folder's own
(``results/mlflow.db``) unless ``--store`` says otherwise. A study's notes cite this for the
diagnostics its ledger does not hold (the ledger keeps the score and the SE-Net's metrics).
"""

from __future__ import annotations

import glob
import json
from pathlib import Path

import numpy as np
import typer

app = typer.Typer(add_completion=False)


@app.command()
def main(
    runs: str = typer.Argument(..., help="a glob of run folders, e.g. 'results/runs/pacman_*'"),
    keys: str = typer.Option("score,length", help="comma-separated metric names"),
    block: int = typer.Option(50, help="episodes per block"),
    store: str = typer.Option("sqlite:///results/mlflow.db", help="the MLflow tracking URI"),
) -> None:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(store)
    for folder in sorted(glob.glob(runs)):
        run_id = json.loads((Path(folder) / "run.json").read_text())["run_id"]
        print(f"{Path(folder).name}  (blocks of {block} episodes)")
        for key in keys.split(","):
            # a step logged twice (a resumed run) keeps its latest value, as plots.data.run_history
            history = sorted(
                client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp)
            )
            values = np.array(list({m.step: m.value for m in history}.values()))
            means = [values[i : i + block].mean() for i in range(0, len(values), block)]
            print(f"  {key:14s}" + "".join(f"{m:9.3f}" for m in means))


if __name__ == "__main__":
    app()
