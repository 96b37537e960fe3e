"""`serlfd runs` and `serlfd view RUN`: the tracked runs as a table, a run's Rerun recording.

`serlfd runs` prints a table that fits 80 terminal columns (``NARROW``: short domain names and run
ids, nothing cut to "…"), every column with ``--wide``, and ``--format csv|json|markdown`` for
scripts and papers (csv and json: every column of ``runs_table`` with full values).

Both read the MLflow store the trainer writes (see ``serlfd_cli.tracking.mlflow``): the
embedded ``sqlite:///<results>/mlflow.db`` by default, ``$MLFLOW_TRACKING_URI`` or
``--tracking-uri`` otherwise. The command functions use ``Annotated`` typer options, so they
can be registered as they are (``app.command("runs")(runs_command)``) and called directly.
"""

from __future__ import annotations

import math
import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from serlfd_cli.errors import SerlfdError, check_choice
from serlfd_cli.tracking import (
    AGENT_TAG,
    DOMAIN_TAG,
    KIND_TAG,
    LABEL_TAG,
    MLFLOW_PARENT_TAG,
    PROFILE_TAG,
    RERUN_PATH_TAG,
    SEED_TAG,
    VARIANT_TAG,
    masked_uri,
    without_masked_password,
)
from serlfd_cli.tracking.lookup import find_tracked_run, latest_metric, store_missing, tracked_runs

if TYPE_CHECKING:
    import pandas as pd
    from mlflow import MlflowClient
    from mlflow.entities import Run

COLUMNS = [
    "domain",
    "agent",
    "variant",
    "label",
    "seed",
    "profile",
    "episodes",
    "score_100",
    "success_rate_100",
    "status",
    "run_id",
    "start_time",
    "run_name",
    "kind",
    "parent_run_id",
    "experiment",
]

TrackingUriOption = Annotated[
    str | None,
    typer.Option(
        "--tracking-uri",
        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///<results>/mlflow.db).",
    ),
]
ResultsOption = Annotated[
    Path, typer.Option("--results", help="Results folder holding mlflow.db and the runs.")
]


def _seed(text: str | None) -> Any:
    try:
        return int(text) if text is not None else None
    except ValueError:
        return text


def runs_table(tracking_uri: str, include_parents: bool = False) -> pd.DataFrame:
    """One row per tracked run: domain, agent, variant, seed, profile, episodes (last step of
    ``score``), score_100, success_rate_100 (latest values), status, run_id, start_time (UTC),
    run_name, kind, parent_run_id, experiment. Sorted by domain, agent, variant, label, seed, start."""
    import pandas as pd

    from serlfd_cli.tracking.mlflow import open_client

    client = open_client(tracking_uri)
    rows = []
    for run, experiment in tracked_runs(client, include_parents=include_parents):
        tags = run.data.tags
        _, episodes = latest_metric(run, "score")
        rows.append(
            {
                "domain": tags.get(DOMAIN_TAG),
                "agent": tags.get(AGENT_TAG),
                "variant": tags.get(VARIANT_TAG),
                "label": tags.get(LABEL_TAG) or tags.get(VARIANT_TAG),
                "seed": _seed(tags.get(SEED_TAG)),
                "profile": tags.get(PROFILE_TAG),
                "episodes": episodes or 0,
                "score_100": latest_metric(run, "score_100")[0],
                "success_rate_100": latest_metric(run, "success_rate_100")[0],
                "status": run.info.status,
                "run_id": run.info.run_id,
                "start_time": pd.to_datetime(run.info.start_time, unit="ms", utc=True),
                "run_name": run.info.run_name,
                "kind": tags.get(KIND_TAG),
                "parent_run_id": tags.get(MLFLOW_PARENT_TAG),
                "experiment": experiment,
            }
        )
    df = pd.DataFrame(rows, columns=COLUMNS)
    if not df.empty:
        df = df.sort_values(
            ["domain", "agent", "variant", "label", "seed", "start_time"],
            na_position="last",
            key=_sort_key,
        )
        df = df.reset_index(drop=True)
    return df


def _sort_key(col: pd.Series) -> pd.Series:
    return col.astype(str) if col.name in ("domain", "agent", "variant", "label") else col


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


# --- `serlfd runs`: what is shown, and how ----------------------------------------------------
FORMATS = ("table", "csv", "json", "markdown")
SHORT_ID = 8  # characters of a run id in the narrow table; `view` and `--resume` take a prefix
STATUS_COLOURS = {"FINISHED": "green", "RUNNING": "cyan", "FAILED": "red", "KILLED": "yellow"}


def _missing(value: Any) -> bool:
    """None, NaN or NaT."""
    if value is None:
        return True
    try:
        import pandas as pd

        return bool(pd.isna(value))
    except (TypeError, ValueError):  # a list or an array: not one missing value
        return False


def _percent(value: Any, digits: int = 0) -> str:
    return "-" if _missing(value) else f"{100 * float(value):.{digits}f}%"


def _short_id(value: Any) -> str:
    return "-" if _missing(value) else str(value)[:SHORT_ID]


def _time(value: Any) -> str:
    return "-" if _missing(value) else value.strftime("%Y-%m-%d %H:%M")


@dataclass(frozen=True)
class Shown:
    """One column of the printed table: its header, the row field it shows, how it is written."""

    header: str
    field: str
    text: Callable[[Any], str] = _fmt
    right: bool = False


NARROW: tuple[Shown, ...] = (
    Shown("domain", "domain", lambda v: _short_domain(v)),
    Shown("agent", "agent"),
    Shown("variant", "label"),  # the group the run is compared in: its variant, or e.g. se-frozen
    Shown("seed", "seed", right=True),
    Shown("ep", "episodes", right=True),
    Shown("score", "score_100", lambda v: _fmt(v, 2), right=True),
    Shown("succ", "success_rate_100", _percent, right=True),
    Shown("status", "status"),
    Shown("profile", "profile"),
    Shown("run", "run_id", _short_id),
)
WIDE: tuple[Shown, ...] = (
    Shown("domain", "domain"),
    Shown("agent", "agent"),
    Shown("variant", "variant"),
    Shown("label", "label"),
    Shown("seed", "seed", right=True),
    Shown("profile", "profile"),
    Shown("episodes", "episodes", right=True),
    Shown("score_100", "score_100", right=True),
    Shown("success_100", "success_rate_100", lambda v: _percent(v, 1), right=True),
    Shown("status", "status"),
    Shown("run_id", "run_id"),
    Shown("parent", "parent_run_id", _short_id),
    Shown("started (UTC)", "start_time", _time),
    Shown("run_name", "run_name"),
)


def _cells(df: pd.DataFrame, shown: tuple[Shown, ...]) -> list[list[str]]:
    return [[col.text(row[col.field]) for col in shown] for row in df.to_dict("records")]


def runs_rich_table(df: pd.DataFrame, wide: bool = False, title: str | None = None):
    """The runs as a rich Table: NARROW columns (fit 80 terminal columns) or WIDE ones."""
    from rich.table import Table
    from rich.text import Text

    shown = WIDE if wide else NARROW
    table = Table(title=title, box=None, pad_edge=False, padding=(0, 1), title_justify="left")
    for col in shown:
        table.add_column(
            col.header,
            justify="right" if col.right else "left",
            no_wrap=True,
            header_style="bold",
        )
    status_at = [c.field for c in shown].index("status")
    for cells in _cells(df, shown):
        # Text, not markup: a label such as "se[0]" is shown as it is
        row = [Text(cell) for cell in cells]
        row[status_at].stylize(STATUS_COLOURS.get(cells[status_at], ""))
        table.add_row(*row)
    return table


def runs_markdown(df: pd.DataFrame, wide: bool = False) -> str:
    """A pipe table (GitHub / pandoc markdown) of the same columns as the terminal table."""
    shown = WIDE if wide else NARROW

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    lines = [line([c.header for c in shown])]
    lines.append("|" + "|".join("---:" if c.right else "---" for c in shown) + "|")
    lines += [line(cells) for cells in _cells(df, shown)]
    return "\n".join(lines) + "\n"


def _records(df: pd.DataFrame) -> list[dict[str, Any]]:
    """Every column, full values: NaN as None, times as ISO 8601 (UTC), seeds as integers."""
    out = []
    for row in df.to_dict("records"):
        record = {}
        for key in COLUMNS:
            value = row.get(key)
            if _missing(value):
                value = None
            elif key == "start_time":
                value = value.isoformat()
            elif hasattr(value, "item"):  # numpy scalars
                value = value.item()
            record[key] = value
        out.append(record)
    return out


def runs_json(df: pd.DataFrame) -> str:
    import json

    return json.dumps(_records(df), indent=2) + "\n"


def runs_csv(df: pd.DataFrame) -> str:
    import csv
    import io

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for record in _records(df):
        writer.writerow({k: "" if v is None else v for k, v in record.items()})
    return buffer.getvalue()


def _short_domain(name: Any) -> str:
    """The narrow table's name of a domain (--wide and the machine formats keep the full one)."""
    from serlfd_cli.envs import DOMAINS

    return DOMAINS[name].label if name in DOMAINS else _fmt(name)


def _full_domain(name: str) -> str:
    """A domain filter: the full name, the short one of the table, or the env id."""
    from serlfd_cli.envs import DOMAINS, domain_name

    short = {spec.label: spec.name for spec in DOMAINS.values()}
    return short.get(name) or domain_name(name)


def runs_command(
    tracking_uri: TrackingUriOption = None,
    results: ResultsOption = Path("results"),
    domain: Annotated[
        str | None, typer.Option(help="Only this domain (full or short name, e.g. push-simple).")
    ] = None,
    agent: Annotated[str | None, typer.Option(help="Only this agent.")] = None,
    variant: Annotated[str | None, typer.Option(help="Only this variant or label.")] = None,
    profile: Annotated[str | None, typer.Option(help="Only this profile.")] = None,
    parents: Annotated[
        bool, typer.Option("--parents", help="Also list parent (group) runs.")
    ] = False,
    wide: Annotated[
        bool,
        typer.Option(
            "--wide",
            help="Every column: full names and run ids, variant and label, parent, start time, run name.",
        ),
    ] = False,
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="table (for a terminal), csv or json (every column, for scripts) or markdown.",
        ),
    ] = "table",
) -> None:
    """List the tracked runs, sorted by domain, agent, variant, seed: episodes, score, status."""
    from rich.console import Console

    from serlfd_cli.tracking.mlflow import resolve_tracking_uri

    check_choice(fmt, FORMATS, "format", field="--format", verb="use")
    wanted_domain = _full_domain(domain) if domain is not None else None
    if tracking_uri is None and Path(results).exists() and not Path(results).is_dir():
        raise SerlfdError("is a file, not a results folder", path=results, field="--results")
    console = Console()
    notes = Console(stderr=True) if fmt in ("csv", "json") else console  # stdout stays parseable
    uri = resolve_tracking_uri(results, tracking_uri)
    shown = masked_uri(uri)
    if store_missing(uri):
        notes.print(f"no runs tracked yet ({shown} does not exist)")
        df = None
    else:
        df = runs_table(uri, include_parents=parents)
        for column, wanted in (("domain", wanted_domain), ("agent", agent), ("profile", profile)):
            if wanted is not None:
                df = df[df[column] == wanted]
        if variant is not None:
            df = df[(df["variant"] == variant) | (df["label"] == variant)]
        if df.empty:
            notes.print(f"no tracked runs match in {shown}")
    if fmt in ("csv", "json"):
        import pandas as pd

        rows = df if df is not None else pd.DataFrame(columns=COLUMNS)
        sys.stdout.write(runs_csv(rows) if fmt == "csv" else runs_json(rows))
        return
    if df is None or df.empty:
        return
    if fmt == "markdown":
        sys.stdout.write(runs_markdown(df, wide=wide))
        return
    table = fit_table(
        runs_rich_table(
            df, wide=wide, title=f"{len(df)} run{'s' if len(df) != 1 else ''} in {shown}"
        ),
        console,
    )
    needed = natural_width(table, console)
    if needed > console.width:  # still wider than the terminal: let the terminal wrap, never cut
        console = Console(width=needed)
    console.print(table)


def fit_table(table, console):
    """Two spaces between columns where the console is wide enough, else one (80 columns)."""
    table.collapse_padding = False
    if natural_width(table, console) > console.width:
        table.collapse_padding = True
    return table


def natural_width(table, console) -> int:
    """The width the table takes when nothing is cut (rich otherwise caps it at the console's)."""
    return console.measure(table, options=console.options.update_width(10_000)).maximum


def recording_path(client: MlflowClient, run: Run, results: Path) -> Path:
    """The run's ``.rrd``: the file named by its ``serlfd.rerun_path`` tag (relative paths are
    relative to ``results``), else a ``.rrd`` artifact of the run, downloaded to
    ``<results>/rerun_downloads/<run_id>/``."""
    from serlfd_cli.tracking.mlflow import with_retry

    tagged = run.data.tags.get(RERUN_PATH_TAG)
    if tagged:
        path = Path(tagged).expanduser()
        if not path.is_absolute():
            path = Path(results) / path
        if path.is_file():
            return path.resolve()
    try:
        listing = with_retry(client.list_artifacts, run.info.run_id)
        candidates = [f.path for f in listing if not f.is_dir and f.path.endswith(".rrd")]
        for folder in (f.path for f in listing if f.is_dir and f.path in ("rerun", "recordings")):
            candidates += [
                f.path
                for f in with_retry(client.list_artifacts, run.info.run_id, folder)
                if not f.is_dir and f.path.endswith(".rrd")
            ]
    except Exception:
        candidates = []
    if candidates:
        dst = Path(results).resolve() / "rerun_downloads" / run.info.run_id
        dst.mkdir(parents=True, exist_ok=True)
        return Path(
            with_retry(client.download_artifacts, run.info.run_id, sorted(candidates)[0], str(dst))
        )
    if tagged:
        raise SerlfdError(
            f"the Rerun recording of run {run.info.run_id} is missing", path=tagged, field="RUN"
        )
    raise SerlfdError(
        f"run {run.info.run_id} has no Rerun recording (train with tracking.rerun_every > 0)",
        field="RUN",
    )


def view_command(
    run: Annotated[
        str,
        typer.Argument(
            help="Run id, unique id prefix or run name (see `serlfd runs`), or a .rrd file."
        ),
    ],
    tracking_uri: TrackingUriOption = None,
    results: ResultsOption = Path("results"),
) -> None:
    """Open a run's Rerun recording (camera, predicates, utilities, rewards) in the viewer."""
    from rich.console import Console

    from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri
    from serlfd_cli.tracking.rerun import open_viewer

    if run.endswith(".rrd") and Path(run).is_file():  # a recording file (serlfd eval --record)
        Console().print(open_viewer(Path(run)), highlight=False, soft_wrap=True)
        return
    uri = resolve_tracking_uri(results, tracking_uri)
    if store_missing(uri):
        raise SerlfdError(
            f"no runs tracked yet ({masked_uri(uri)} does not exist)", field="--tracking-uri"
        )
    client = open_client(uri)
    found = find_tracked_run(client, run)
    Console().print(
        open_viewer(recording_path(client, found, results)), highlight=False, soft_wrap=True
    )


def sync_command(
    run: Annotated[
        str, typer.Argument(help="The run folder, or the MLflow run id (or prefix, or name).")
    ],
    tracking_uri: Annotated[
        str | None,
        typer.Option(
            "--tracking-uri",
            help="MLflow tracking URI (default: the one the run was started with, as its "
            "spool records it, when this user's serlfd wrote it there (else it is asked for), "
            "else $MLFLOW_TRACKING_URI, else sqlite:///<results>/mlflow.db).",
        ),
    ] = None,
    results: ResultsOption = Path("results"),
) -> None:
    """Send what a run could not send to its tracking store (its run folder's spool), in order.

    Only to a store the user names: ``--tracking-uri``, or the one the folder's spool names when
    this user's serlfd sealed it there (or the user confirms it on a terminal). Only the run's own
    records, and only files inside the run folder, are sent."""
    from serlfd_cli.tracking import RUN_DIR_TAG
    from serlfd_cli.tracking.mlflow import (
        _is_permanent,
        open_client,
        reason,
        resolve_tracking_uri,
        send_record,
    )
    from serlfd_cli.tracking.spool import SENT_NAME, SPOOL_NAME, Spool, describe

    folder = Path(run)
    found_in = None  # the store the run was looked up in: the user's
    if not folder.is_dir():
        uri = resolve_tracking_uri(results, tracking_uri)
        if store_missing(uri):
            raise SerlfdError(
                f"no run folder {run!r} and no tracking store {masked_uri(uri)}", field="RUN"
            )
        found = find_tracked_run(open_client(uri), run)
        tagged = found.data.tags.get(RUN_DIR_TAG)
        if not tagged or not Path(tagged).is_dir():
            raise SerlfdError(
                f"run {found.info.run_id} has no run folder on this machine ({tagged})", field="RUN"
            )
        folder, found_in = Path(tagged), uri
    if not any((folder / name).exists() for name in (SPOOL_NAME, SENT_NAME)):
        raise SerlfdError(
            "no tracking spool in this folder (not a tracked run folder)", path=folder
        )
    spool = Spool(folder)
    try:
        pending = spool.unsent()
        if tracking_uri is not None and tracking_uri.strip():
            uri = tracking_uri.strip()
        elif found_in is not None:
            uri = found_in
        elif spool.uri:
            uri = _folder_uri(spool, folder)
        else:
            uri = resolve_tracking_uri(results, None)
        shown = masked_uri(uri)
        if not pending:
            typer.echo(f"nothing to send: {shown} has every record of {folder}", err=True)
            return
        client = open_client(uri)
        run_id = spool.run_id or pending[0]["run"]
        try:
            client.get_run(run_id)
        except Exception as exc:  # noqa: BLE001 - a wrong store: send nothing there
            raise SerlfdError(
                f"run {run_id} is not in {shown} ({reason(exc)}); give the store it was started in "
                "with --tracking-uri",
                path=folder,
            ) from None
        sent: list[dict] = []
        for record in pending:
            try:
                send_record(client, record, folder=folder, run_id=run_id)
            except Exception as exc:  # noqa: BLE001 - named in one line below
                if not _is_permanent(exc):
                    raise SerlfdError(
                        f"{shown} stopped answering ({reason(exc)}) after {describe(sent)} of "
                        f"{describe(pending)}; the rest stay in {spool.path}: run `serlfd sync "
                        f"{shlex.quote(str(folder))}` again",
                    ) from None
                kept = spool.reject(record, reason(exc))
                typer.echo(
                    f"the store refused a record ({record['op']}: {reason(exc)}); kept in {kept}",
                    err=True,
                )
            spool.ack(record["seq"])
            sent.append(record)
        typer.echo(f"sent {describe(sent)} of {folder} to {shown}; nothing left to send", err=True)
    finally:
        spool.close()


def _folder_uri(spool, folder: Path) -> str:
    """The store a run folder's spool names, when it may be used: sealed by this user's serlfd
    for this folder, or confirmed by the user on a terminal. Its password was never stored: it
    comes from the environment (MLFLOW_TRACKING_PASSWORD), or the store refuses."""
    uri = without_masked_password(spool.uri)
    if spool.sealed:
        return uri
    where = (
        f"the run folder names the tracking store {masked_uri(spool.uri)}, and serlfd did not "
        "write it there for you"
    )
    if sys.stdin is not None and sys.stdin.isatty():
        if typer.confirm(f"{where}: send the run's records to it?", default=False, err=True):
            return uri
        raise SerlfdError(
            "nothing sent; give the store to send to with --tracking-uri", path=folder
        )
    raise SerlfdError(
        f"{where}; nothing sent: give the store to send to with --tracking-uri", path=folder
    )
