"""Finding what the trainer tracked: the serlfd runs of an MLflow store, one run by a reference.

Shared by the commands that read the store (``serlfd runs``, ``view``, ``sync``, ``explain``), by
``serlfd train --resume RUN`` and by the grid's progress table. Like the package file it imports
no mlflow at import time.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from serlfd_cli.errors import SerlfdError
from serlfd_cli.tracking import KIND_SEED, KIND_TAG

if TYPE_CHECKING:
    from mlflow import MlflowClient
    from mlflow.entities import Run


def latest_metric(run: Run, key: str) -> tuple[float, int | None]:
    """(value, step) of the run's latest ``key`` (MLflow keeps the value at the largest step)."""
    for metric in run.data.to_proto().metrics:
        if metric.key == key:
            return float(metric.value), int(metric.step)
    return math.nan, None


def store_missing(tracking_uri: str) -> bool:
    """The URI names a local SQLite store that does not exist yet (nothing tracked)."""
    from serlfd_cli.tracking.mlflow import sqlite_path

    db = sqlite_path(tracking_uri)
    return db is not None and not db.exists()


def all_experiments(client: MlflowClient) -> list:
    """Every active experiment of the store, page by page."""
    from mlflow.entities import ViewType

    from serlfd_cli.tracking.mlflow import with_retry

    experiments, token = [], None
    while True:
        page = with_retry(
            client.search_experiments, view_type=ViewType.ACTIVE_ONLY, page_token=token
        )
        experiments.extend(page)
        token = page.token
        if not token:
            return experiments


def tracked_runs(client: MlflowClient, include_parents: bool = False) -> list[tuple[Run, str]]:
    """Every serlfd run in the store (seed runs; parents too when asked), with its experiment name."""
    from mlflow.entities import ViewType

    from serlfd_cli.tracking.mlflow import with_retry

    experiments = all_experiments(client)
    names = {e.experiment_id: e.name for e in experiments}
    ids = list(names)
    filter_string = "" if include_parents else f"tags.`{KIND_TAG}` = '{KIND_SEED}'"
    found: list[tuple[Run, str]] = []
    for start in range(0, len(ids), 100):
        token = None
        while True:
            page = with_retry(
                client.search_runs,
                ids[start : start + 100],
                filter_string=filter_string,
                run_view_type=ViewType.ACTIVE_ONLY,
                max_results=1000,
                page_token=token,
            )
            found.extend(
                (r, names.get(r.info.experiment_id, "")) for r in page if KIND_TAG in r.data.tags
            )
            token = page.token
            if not token:
                break
    return found


def find_tracked_run(client: MlflowClient, ref: str) -> Run:
    """A run by id, unique id prefix or run name; SerlfdError when none or several match."""
    from mlflow.exceptions import MlflowException

    from serlfd_cli.tracking.mlflow import with_retry

    ref = ref.strip()
    if not ref:
        raise SerlfdError("give a run id, id prefix or run name", field="RUN")
    try:
        return with_retry(client.get_run, ref)
    except MlflowException:
        pass
    matches = [
        r
        for r, _ in tracked_runs(client, include_parents=True)
        if r.info.run_id.startswith(ref) or r.info.run_name == ref
    ]
    if not matches:
        raise SerlfdError(f"no tracked run matches {ref!r} (see `serlfd runs`)", field="RUN")
    if len(matches) > 1:
        listed = ", ".join(f"{r.info.run_id[:12]} ({r.info.run_name})" for r in matches[:5])
        more = f" and {len(matches) - 5} more" if len(matches) > 5 else ""
        raise SerlfdError(
            f"{ref!r} matches {len(matches)} runs: {listed}{more}; give more of the id", field="RUN"
        )
    return matches[0]
