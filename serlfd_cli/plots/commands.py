"""`serlfd plot curves|diagnostics|table|explain`: figures and tables from the tracked runs.

The command functions use ``Annotated`` typer options (as ``serlfd_cli.tracking.runs`` does), so they can be
registered as they are (``plot_app.command("curves")(curves_command)``) and called directly.

Store. All four read the MLflow store the trainer writes: ``--tracking-uri`` if given, else
``$MLFLOW_TRACKING_URI``, else ``sqlite:///<results>/mlflow.db``
(``serlfd_cli.tracking.mlflow.resolve_tracking_uri``); a bare path to an ``.db`` file works too. A
missing SQLite store, an unknown run, no matching runs or a missing explanation record is a
``SerlfdError`` (one line on stderr from ``serlfd``, exit code 2), as is any MLflow error.

Outputs go to files first (printed), then, unless ``--no-log-to-mlflow``, to MLflow:

- ``curves``/``diagnostics``/``table``: the files are logged as artifacts of a **figures run**
  in every plotted experiment ``"<domain>/<agent>"``: a parent run (``serlfd.kind = "parent"``,
  so ``load_histories`` and the seed listings skip it) named ``figures`` and tagged
  ``serlfd.profile = <--profile>`` (``all`` when no profile was given). It is created once
  (``MlflowTracker.start_parent``, then ended FINISHED) and reused by name, kind and profile
  afterwards; logging the same file name again replaces that artifact. Figures go under
  ``figures/``, the table files under ``tables/``. The curves figure and the table show every
  plotted experiment, so each experiment's figures run holds the whole file; ``diagnostics``
  makes one figure per (domain, agent), logged to that experiment's figures run only.
- ``explain``: the figure is logged back to the explained run itself, under ``figures/``.
"""

from __future__ import annotations

import contextlib
import re
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from serlfd_cli.errors import SerlfdError
from serlfd_cli.tracking import (
    AGENT_TAG,
    DOMAIN_TAG,
    KIND_PARENT,
    KIND_TAG,
    PROFILE_TAG,
    SEED_TAG,
    VARIANT_TAG,
    mask_secrets,
    masked_uri,
)
from serlfd_cli.tracking.runs import ResultsOption, TrackingUriOption

if TYPE_CHECKING:
    from mlflow import MlflowClient

    from serlfd_cli.tracking.mlflow import MlflowTracker

FIGURES_RUN_NAME = "figures"
ALL_PROFILES = "all"  # the profile tag of a figures run made without --profile
FIGURES_DIR = "figures"
TABLES_DIR = "tables"
_EXPLAIN_RE = re.compile(r"(?:^|/)episode_(\d+)\.npz$")
_SWAPPED_RE = re.compile(r"(?:^|/)swapped_(\d+)\.npz$")

SmoothOption = Annotated[
    int,
    typer.Option(
        "--smooth", min=1, help="Trailing moving average over this many episodes (1 = none)."
    ),
]
LabelsOption = Annotated[
    str | None,
    typer.Option(
        "--label",
        help="Only these groups (comma list): a run's serlfd.label tag, else its variant.",
    ),
]
ProfileOption = Annotated[
    str | None,
    typer.Option(
        "--profile", help="Only runs of this recipe profile (smoke, quick, paper); default: all."
    ),
]
LogToMlflowOption = Annotated[
    bool,
    typer.Option(
        "--log-to-mlflow/--no-log-to-mlflow",
        help="Also log the files as MLflow artifacts (a 'figures' parent run per experiment; for explain, the run itself).",
    ),
]


# --------------------------------------------------------------------------------------------
# Shared helpers
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _mlflow_errors(uri: str) -> Iterator[None]:
    """MLflow's own errors (a remote server down, a bad URI, ...) as one-line SerlfdErrors."""
    from mlflow.exceptions import MlflowException

    try:
        yield
    except MlflowException as exc:
        message = " ".join(str(exc.message).split())
        raise SerlfdError(f"MLflow: {mask_secrets(message)}", path=masked_uri(uri)) from None


def _store(results: Path, tracking_uri: str | None) -> str:
    """The resolved tracking URI; a missing SQLite store is a SerlfdError."""
    from serlfd_cli.plots.data import store_uri
    from serlfd_cli.tracking.mlflow import resolve_tracking_uri

    return store_uri(resolve_tracking_uri(results, tracking_uri))


def _histories(uri: str, profile: str | None):
    from serlfd_cli.plots.data import load_histories

    df = load_histories(uri, profile=profile)
    if df.empty:
        which = f" with profile {profile!r}" if profile is not None else ""
        raise SerlfdError(
            f"no finished seed runs{which} in {masked_uri(uri)} (see `serlfd runs`)",
            field="--profile" if profile else None,
        )
    return df


def figures_run_id(tracker: MlflowTracker, domain: str, agent: str, profile: str | None) -> str:
    """The id of experiment ``"<domain>/<agent>"``'s figures run for this profile: the newest
    active run with ``serlfd.kind = "parent"``, run name ``figures`` and that ``serlfd.profile``
    tag (``all`` for None), else a new one (created FINISHED)."""
    from mlflow.entities import ViewType

    from serlfd_cli.plots.data import _quoted
    from serlfd_cli.tracking.mlflow import with_retry

    tag_profile = profile if profile is not None else ALL_PROFILES
    exp_id = tracker.experiment_id(domain, agent)
    filter_string = (
        f"tags.`{KIND_TAG}` = '{KIND_PARENT}' and attributes.run_name = '{FIGURES_RUN_NAME}'"
        f" and tags.`{PROFILE_TAG}` = {_quoted(tag_profile, 'profile')}"
    )
    found = with_retry(
        tracker.client.search_runs,
        [exp_id],
        filter_string=filter_string,
        run_view_type=ViewType.ACTIVE_ONLY,
        max_results=1,
        order_by=["attributes.start_time DESC"],
    )
    if found:
        return found[0].info.run_id
    run_id = tracker.start_parent(domain, agent, tag_profile, FIGURES_RUN_NAME)
    tracker.set_terminated("FINISHED", run_id=run_id)
    return run_id


def log_to_figures_runs(
    results: Path,
    uri: str,
    panels: Sequence[tuple[str, str]],
    profile: str | None,
    paths: Sequence[Path],
    artifact_dir: str,
) -> list[str]:
    """Log ``paths`` under ``artifact_dir`` of each panel's figures run; returns the run ids."""
    from serlfd_cli.tracking.mlflow import MlflowTracker

    tracker = MlflowTracker(results, uri)
    run_ids = []
    for domain, agent in panels:
        run_id = figures_run_id(tracker, domain, agent, profile)
        for path in paths:
            tracker.log_artifact(path, artifact_dir, run_id=run_id)
        run_ids.append(run_id)
        names = ", ".join(f"{artifact_dir}/{p.name}" for p in paths)
        typer.echo(f"logged {names} to MLflow run {run_id} ({FIGURES_RUN_NAME}, {domain}/{agent})")
    return run_ids


def recorded_episodes(client: MlflowClient, run_id: str, swapped: bool = False) -> list[int]:
    """The episodes K of the run's ``explain/episode_<K>.npz`` artifacts (``swapped_<K>.npz``
    with ``swapped``), sorted."""
    from serlfd_cli.tracking.explanations import ARTIFACT_DIR
    from serlfd_cli.tracking.mlflow import with_retry

    listing = with_retry(client.list_artifacts, run_id, ARTIFACT_DIR)
    found = set()
    for info in listing:
        match = (_SWAPPED_RE if swapped else _EXPLAIN_RE).search(info.path)
        if match and not info.is_dir:
            found.add(int(match.group(1)))
    return sorted(found)


def _slug(value: object) -> str:
    return re.sub(r"[^\w.\-]+", "-", str(value)).strip("-") or "unknown"


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------


def curves_command(
    results: ResultsOption = Path("results"),
    tracking_uri: TrackingUriOption = None,
    profile: ProfileOption = None,
    minmax: Annotated[
        bool,
        typer.Option(
            "--minmax/--no-minmax", help="Band = min..max over seeds instead of mean ± std."
        ),
    ] = False,
    smooth: SmoothOption = 1,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output stem: writes <out>.png and <out>.pdf (default: <results>/figures/curves[.minmax]).",
        ),
    ] = None,
    log_to_mlflow: LogToMlflowOption = True,
    label: LabelsOption = None,
) -> None:
    """Learning curves of every tracked variant (the paper's Fig. 3): one panel per domain and agent."""
    if smooth < 1:
        raise SerlfdError(f"must be >= 1, got {smooth}", field="--smooth")
    uri = _store(results, tracking_uri)
    with _mlflow_errors(uri):
        df = _histories(uri, profile)
        df = _filter_runs(df, None, None, _comma_list(label, "--label"), None)
        from serlfd_cli.plots.curves import plot_curves, save_figure
        from serlfd_cli.plots.data import panel_keys

        stem = (
            out
            if out is not None
            else Path(results) / FIGURES_DIR / ("curves.minmax" if minmax else "curves")
        )
        paths = save_figure(plot_curves(df, minmax=minmax, smooth=smooth), stem)
        for path in paths:
            typer.echo(str(path))
        if log_to_mlflow:
            log_to_figures_runs(results, uri, panel_keys(df), profile, paths, FIGURES_DIR)


def _comma_list(value: str | None, option: str) -> list[str] | None:
    if value is None:
        return None
    items = [v.strip() for v in value.split(",") if v.strip()]
    if not items:
        raise SerlfdError("expected a comma-separated list, got nothing", field=option)
    return items


def _filter_runs(df, domain, agent, labels, variants):
    """The rows of the chosen runs; a filter that matches nothing names what there is.

    ``--variant`` matches the run's variant (``base_variant`` where the frame has it: its
    ``variant`` column is then the run's label), ``--label`` its group (``run_labels``)."""
    from serlfd_cli.plots.diagnostics import run_labels

    base = "base_variant" if "base_variant" in df.columns else "variant"
    if domain is not None:
        from serlfd_cli.envs import DOMAINS, domain_name

        names = {n for spec in DOMAINS.values() for n in (spec.name, spec.short_title, spec.env_id)}
        domain = domain_name(domain, "--domain") if domain in names else domain
    checks = [
        ("--domain", df["domain"].astype(str), None if domain is None else [domain]),
        ("--agent", df["agent"].astype(str), None if agent is None else [agent]),
        ("--variant", df[base].astype(str), variants),
        ("--label", run_labels(df), labels),
    ]
    for option, column, wanted in checks:
        if wanted is None:
            continue
        keep = column.isin(wanted)
        if not keep.any():
            have = ", ".join(sorted(set(column))) or "none"
            raise SerlfdError(f"no runs match {', '.join(wanted)} (tracked: {have})", field=option)
        df = df[keep]
    return df


def diagnostics_command(
    results: ResultsOption = Path("results"),
    tracking_uri: TrackingUriOption = None,
    profile: ProfileOption = None,
    domain: Annotated[
        str | None, typer.Option("--domain", help="Only this domain (e.g. robot-push).")
    ] = None,
    agent: Annotated[
        str | None, typer.Option("--agent", help="Only this agent (td3, sac, sql).")
    ] = None,
    label: Annotated[
        str | None,
        typer.Option(
            "--label",
            help="Only these groups (comma list); a run's group is its serlfd.label tag, else its variant.",
        ),
    ] = None,
    variant: Annotated[
        str | None,
        typer.Option("--variant", help="Only these variants (comma list; the serlfd.variant tag)."),
    ] = None,
    smooth: SmoothOption = 20,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output stem: writes <out>.png and <out>.pdf, suffixed _<domain>_<agent> when several are plotted (default: <results>/figures/diagnostics).",
        ),
    ] = None,
    log_to_mlflow: LogToMlflowOption = True,
) -> None:
    """SE-Net diagnostics over episodes (held-out discriminator, logit parts, shaping, |u|,
    explanation accuracy, outcomes), mean ± std over seeds per group of runs.

    One figure per (domain, agent) left after the filters: written to ``<out>.png|pdf`` when
    there is one, to ``<out>_<domain>_<agent>.png|pdf`` each when there are several. Each figure
    is logged to its own experiment's figures run (``figures/``).
    """
    if smooth < 1:
        raise SerlfdError(f"must be >= 1, got {smooth}", field="--smooth")
    labels = _comma_list(label, "--label")
    variants = _comma_list(variant, "--variant")
    uri = _store(results, tracking_uri)
    with _mlflow_errors(uri):
        df = _histories(uri, profile)
        from serlfd_cli.plots.curves import save_figure
        from serlfd_cli.plots.data import panel_keys
        from serlfd_cli.plots.diagnostics import plot_diagnostics

        df = _filter_runs(df, domain, agent, labels, variants)
        stem = Path(out) if out is not None else Path(results) / FIGURES_DIR / "diagnostics"
        pairs = panel_keys(df)
        for d, a in pairs:
            rows = df[(df["domain"] == d) & (df["agent"] == a)]
            target = (
                stem if len(pairs) == 1 else stem.with_name(f"{stem.name}_{_slug(d)}_{_slug(a)}")
            )
            paths = save_figure(plot_diagnostics(rows, smooth=smooth), target)
            for path in paths:
                typer.echo(str(path))
            if log_to_mlflow:
                log_to_figures_runs(results, uri, [(d, a)], profile, paths, FIGURES_DIR)


def table_command(
    results: ResultsOption = Path("results"),
    tracking_uri: TrackingUriOption = None,
    profile: ProfileOption = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output stem: writes <out>.md and <out>.csv (default: <results>/tables/final_scores).",
        ),
    ] = None,
    log_to_mlflow: LogToMlflowOption = True,
    label: LabelsOption = None,
) -> None:
    """Final scores per domain, agent and variant (mean ± std, IQM with its bootstrap CI, n) beside the paper's."""
    uri = _store(results, tracking_uri)
    with _mlflow_errors(uri):
        df = _histories(uri, profile)
        df = _filter_runs(df, None, None, _comma_list(label, "--label"), None)
        from serlfd_cli.plots.data import panel_keys
        from serlfd_cli.plots.table import results_table, write_table

        table = results_table(df)
        stem = out if out is not None else Path(results) / TABLES_DIR / "final_scores"
        paths = write_table(table, stem)
        typer.echo(paths[0].read_text(encoding="utf-8"), nl=False)
        for path in paths:
            typer.echo(str(path))
        if log_to_mlflow:
            log_to_figures_runs(results, uri, panel_keys(df), profile, paths, TABLES_DIR)


def explain_command(
    run: Annotated[
        str, typer.Argument(help="Run id, unique id prefix or run name (see `serlfd runs`).")
    ],
    episode: Annotated[
        int | None,
        typer.Option(
            "--episode",
            help="Episode K of the run's record explain/episode_<K>.npz, as recorded (default: the last).",
        ),
    ] = None,
    results: ResultsOption = Path("results"),
    tracking_uri: TrackingUriOption = None,
    max_steps: Annotated[
        int,
        typer.Option(
            "--max-steps", min=1, help="Steps shown (evenly spread, first and last included)."
        ),
    ] = 8,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output stem (default: in <results>/figures/, named after the run's domain, "
            "agent, variant and seed and the episode, e.g. explain_robot-push_td3_se_seed777_ep40).",
        ),
    ] = None,
    log_to_mlflow: LogToMlflowOption = True,
    swapped: Annotated[
        bool,
        typer.Option(
            "--swapped",
            help="The greedy episode in the colour layout the demonstrations never show, recorded at the end of a run (explain/swapped_<K>.npz).",
        ),
    ] = False,
) -> None:
    """Self-explanations of one recorded episode (the paper's Figs. 5-6): frames, predicates, utilities."""
    if max_steps < 1:
        raise SerlfdError(f"must be >= 1, got {max_steps}", field="--max-steps")
    from serlfd_cli.tracking.lookup import find_tracked_run
    from serlfd_cli.tracking.mlflow import open_client, with_retry

    uri = _store(results, tracking_uri)
    with _mlflow_errors(uri):
        from serlfd_cli.plots.curves import save_figure
        from serlfd_cli.plots.explain import plot_explanation
        from serlfd_cli.tracking.explanations import artifact_path, load_explanation

        client = open_client(uri)
        found = find_tracked_run(client, run)
        run_id, run_name = found.info.run_id, found.info.run_name
        available = recorded_episodes(client, run_id, swapped=swapped)
        if episode is None and available:
            episode = available[-1]
        wanted = (
            artifact_path(episode, swapped=swapped)
            if episode is not None
            else artifact_path(0, swapped=swapped).replace("_0.npz", "_<K>.npz")
        )
        if episode is None or int(episode) not in available:
            have = (
                f"recorded episodes: {', '.join(map(str, available))}"
                if available
                else (
                    "it has no swapped-layout record (written at the end of a run of an SE variant "
                    "on a robot domain with tracking.rerun_every > 0)"
                    if swapped
                    else "it has no explain/ records (written every tracking.rerun_every episodes by variants with an SE-Net)"
                )
            )
            raise SerlfdError(  # blame --episode only where it was given
                f"run {run_id} ({run_name}) has no {wanted}; {have}",
                field="--episode" if episode is not None and available else "RUN",
            )
        with tempfile.TemporaryDirectory(prefix="serlfd-explain-") as tmp:
            local = with_retry(client.download_artifacts, run_id, wanted, tmp)
            try:
                record = load_explanation(local)
            except SerlfdError as err:  # name the artifact, not the temporary copy
                raise SerlfdError(
                    err.message, path=f"run {run_id}: {wanted}", field=err.field
                ) from None
        tags = found.data.tags
        meta = record.meta
        if out is None:
            parts = [
                _slug(tags.get(DOMAIN_TAG) or meta.get("domain")),
                _slug(tags.get(AGENT_TAG) or meta.get("agent")),
                _slug(tags.get(VARIANT_TAG) or meta.get("variant")),
                f"seed{_slug(tags.get(SEED_TAG) or meta.get('seed'))}",
                f"{'swapped' if swapped else 'ep'}{int(episode)}",
            ]
            out = Path(results) / FIGURES_DIR / ("explain_" + "_".join(parts))
        paths = save_figure(plot_explanation(record, max_steps=max_steps), out)
        for path in paths:
            typer.echo(str(path))
        if log_to_mlflow:
            for path in paths:
                with_retry(client.log_artifact, run_id, str(path), FIGURES_DIR)
            names = ", ".join(f"{FIGURES_DIR}/{p.name}" for p in paths)
            typer.echo(f"logged {names} to MLflow run {run_id} ({run_name})")


__all__ = [
    "curves_command",
    "diagnostics_command",
    "explain_command",
    "figures_run_id",
    "recorded_episodes",
    "table_command",
]
