"""Experiment tracking: MLflow runs (``tracking.mlflow``) and Rerun recordings (``tracking.rerun``).

This package file holds only the tag names every module agrees on; it imports neither mlflow
nor rerun (both take seconds to import), so ``serlfd --help`` stays fast. The classes are
re-exported lazily: ``from serlfd_cli.tracking import MlflowTracker`` works.

Tag names (on every MLflow run the project creates):

- ``serlfd.kind``: ``"seed"`` (one training run) or ``"parent"`` (a group, e.g. an ablation)
- ``serlfd.domain``, ``serlfd.agent``, ``serlfd.variant``, ``serlfd.seed``, ``serlfd.profile``
- ``serlfd.label``: the group the run is compared in (the variant's name unless ``--label``
  names a configuration of it, e.g. ``se-frozen``); figures and tables group by it
- ``serlfd.version`` (``serlfd_cli.__version__``), ``serlfd.git_commit`` (also written to
  MLflow's own ``mlflow.source.git.commit``), ``serlfd.git_dirty``
- ``serlfd.rerun_path``: the run's ``.rrd`` recording, set by the trainer (absolute path)
"""

from __future__ import annotations

from typing import Any

TAG_PREFIX = "serlfd."
KIND_TAG = "serlfd.kind"
DOMAIN_TAG = "serlfd.domain"
AGENT_TAG = "serlfd.agent"
VARIANT_TAG = "serlfd.variant"
LABEL_TAG = "serlfd.label"  # the group a run is plotted in: its variant, or a name like se-frozen
SEED_TAG = "serlfd.seed"
PROFILE_TAG = "serlfd.profile"
VERSION_TAG = "serlfd.version"
GIT_COMMIT_TAG = "serlfd.git_commit"
GIT_DIRTY_TAG = "serlfd.git_dirty"
RESUMED_TAG = "serlfd.resumed_from_episode"
RERUN_PATH_TAG = "serlfd.rerun_path"
RUN_DIR_TAG = "serlfd.run_dir"
RECIPE_DIGEST_TAG = "serlfd.recipe_digest"  # Recipe.digest(): runs are reused only when it matches  # the run folder: checkpoints, recordings, run.json

# MLflow's own tag names (the UI understands them).
MLFLOW_PARENT_TAG = "mlflow.parentRunId"
MLFLOW_GIT_COMMIT_TAG = "mlflow.source.git.commit"

KIND_SEED = "seed"
KIND_PARENT = "parent"

__all__ = [
    "AGENT_TAG",
    "DOMAIN_TAG",
    "GIT_COMMIT_TAG",
    "GIT_DIRTY_TAG",
    "KIND_PARENT",
    "KIND_SEED",
    "KIND_TAG",
    "LABEL_TAG",
    "MLFLOW_GIT_COMMIT_TAG",
    "MLFLOW_PARENT_TAG",
    "MlflowTracker",
    "PROFILE_TAG",
    "RERUN_PATH_TAG",
    "RESUMED_TAG",
    "RUN_DIR_TAG",
    "RECIPE_DIGEST_TAG",
    "RerunRecorder",
    "SEED_TAG",
    "TAG_PREFIX",
    "VARIANT_TAG",
    "VERSION_TAG",
    "find_run",
    "open_viewer",
    "read_recording",
    "resolve_tracking_uri",
]

_LAZY = {
    "MlflowTracker": "serlfd_cli.tracking.mlflow",
    "find_run": "serlfd_cli.tracking.mlflow",
    "resolve_tracking_uri": "serlfd_cli.tracking.mlflow",
    "RerunRecorder": "serlfd_cli.tracking.rerun",
    "read_recording": "serlfd_cli.tracking.rerun",
    "open_viewer": "serlfd_cli.tracking.rerun",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)
