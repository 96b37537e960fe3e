"""``serlfd study list | run | status | report | merge``: the typer commands, thin."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

RESULTS_HELP = "Results folder (ledgers in <results>/<study>/ledger)."
# the text of a module that imports nothing heavy (the help is built when the CLI starts)
EPISODES_HELP = (
    "Rerun the first K episodes (the default is past the random rollouts and 10 episodes in which "
    "the policy acts and learns), or all."
)


def _names(text: str | None) -> list[str] | None:
    return None if not text else [x.strip() for x in text.split(",") if x.strip()]


def _seeds(text: str | None) -> list[int] | None:
    from serlfd_cli.grid.ablate import parse_seeds

    return None if not text else parse_seeds(text)


def list_command(
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
) -> None:
    """Every study file: name, claim, panels, arms, seeds, runs in the ledger."""
    from rich import box
    from rich.console import Console
    from rich.table import Table

    from serlfd_cli.studies.run import ledger_for
    from serlfd_cli.studies.schema import STUDIES_DIR, list_studies

    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    table.add_column("study", no_wrap=True)  # names are copied: never cut
    table.add_column("claim", no_wrap=True)
    table.add_column("panels", no_wrap=True)
    for name in ("arms", "seeds", "runs"):
        table.add_column(name, justify="right", no_wrap=True)
    for study in list_studies():
        have = len(ledger_for(study, results).entries())
        table.add_row(
            study.name,
            "-" if study.claim is None else str(study.claim),
            "\n".join(study.panels),
            str(len(study.arms)),
            str(len(study.seeds)),
            f"{have}/{len(study.cells)}",
        )
    console = Console()
    console.print(f"studies in {STUDIES_DIR}, ledgers in {results}/<study>/ledger", soft_wrap=True)
    console.print(table)


def run_command(
    name: str = typer.Argument(..., help="The study (a file in studies/, without .yaml)."),
    arms: str | None = typer.Option(None, help="Only these arms (comma list of labels)."),
    panels: str | None = typer.Option(None, help="Only these panels (comma list, domain/agent)."),
    seeds: str | None = typer.Option(None, help="Only these seeds (comma list)."),
    workers: int | None = typer.Option(None, help="Parallel runs (default: one per core)."),
    executor: str = typer.Option("process", help="process (a local pool) or ray."),
    ray_address: str | None = typer.Option(None, help="Ray cluster address."),
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
    tracking_uri: str | None = typer.Option(None, help="MLflow tracking URI."),
    device: str = typer.Option("cpu", help="Torch device for every run."),
    threads: int = typer.Option(
        1, help="Torch threads per run (1: the numbers never depend on how many run at once)."
    ),
    progress_every: int | None = typer.Option(
        None, help="Outside a terminal: a progress line per run every N episodes."
    ),
) -> None:
    """Train the runs the study's ledger lacks (resumable: rerun after a kill or Ctrl-C)."""
    from rich.console import Console

    from serlfd_cli.grid.progress import GridProgress
    from serlfd_cli.studies.run import run_study
    from serlfd_cli.tracking import mask_secrets

    console = Console(stderr=True)
    plan = run_study(
        name,
        results,
        workers,
        executor,
        ray_address,
        tracking_uri,
        device,
        _names(arms),
        _names(panels),
        _seeds(seeds),
        progress=GridProgress(console, title=f"study {name}", every=progress_every),
        command=mask_secrets(shlex.join(["serlfd", *sys.argv[1:]])),
        say=lambda text: console.print(text, highlight=False),
        threads=threads,
    )
    console.print(
        f"study {name}: {len(plan.done) + len(plan.copied) + len(plan.found)} runs in the "
        f"ledger, {len(plan.missing)} missing; report with: serlfd study report {name}"
    )


def status_command(
    name: str = typer.Argument(..., help="The study."),
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
    workers: int = typer.Option(2, help="Runs at a time, for the estimate."),
) -> None:
    """What is done, running and missing, with an estimate of the time left."""
    from rich.console import Console
    from rich.table import Table

    from serlfd_cli.grid.progress import duration
    from serlfd_cli.studies.run import status

    out = status(name, results, workers)
    table = Table("panel", "arm", "seed", "state", "detail")
    for row in out["rows"]:
        cell = row["cell"]
        table.add_row(cell.panel, cell.arm, str(cell.seed), row["state"], row["note"])
    console = Console()
    console.print(f"{name}: the ledger in {results / name / 'ledger'}", soft_wrap=True)
    console.print(table)
    counts = {s: sum(r["state"] == s for r in out["rows"]) for s in ("done", "running", "missing")}
    if out["unknown"] and not out["seconds_left"]:
        eta = "time left unknown until a run of its panel has finished"
    else:
        left = duration(out["seconds_left"]) if out["seconds_left"] else "0s"
        more = f" (+{out['unknown']} runs with no pace yet)" if out["unknown"] else ""
        eta = f"about {left} left at {workers} at a time{more}"
    console.print(
        f"{name}: {counts['done']} done, {counts['running']} running, {counts['missing']} "
        f"missing; {eta}"
    )
    for line in out["machines"]:
        console.print(f"  ran on {line}")


def verify_command(
    name: str = typer.Argument(..., help="The study."),
    arms: str | None = typer.Option(None, help="Only these arms (comma list of labels)."),
    seeds: str | None = typer.Option(None, help="Only these seeds (comma list)."),
    episodes: str = typer.Option("10", help=EPISODES_HELP, metavar="K|all"),
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
) -> None:
    """Rerun the ledger's runs (their first K episodes) and compare each history with the
    ledger's bit for bit: exit 0 only when every one is identical. Writes nothing to the ledger."""
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.studies.verify import verify_study

    if episodes.strip().lower() == "all":
        count = None
    else:
        try:
            count = int(episodes)
        except ValueError:
            count = 0
        if count < 1:
            raise SerlfdError(
                f"give a positive number or all, got {episodes!r}", field="--episodes"
            )
    typer.echo(f"{name}: verifying the ledger in {results / name / 'ledger'}")
    verdicts = verify_study(name, results, _names(arms), _seeds(seeds), count, say=typer.echo)
    same = sum(v.identical for v in verdicts)
    typer.echo(f"{name}: {same} of {len(verdicts)} runs identical")
    if same != len(verdicts):
        raise typer.Exit(1)


def report_command(
    name: str = typer.Argument(..., help="The study, or all."),
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
) -> None:
    """Rebuild the study's tables, figures and verdicts from its ledger (no store needed), and results/claims.csv from every study's ledger."""  # noqa: E501  (one line: the help keeps line breaks)
    from serlfd_cli.studies.report import report, write_claims
    from serlfd_cli.studies.schema import list_studies

    names = [s.name for s in list_studies()] if name == "all" else [name]
    for one in names:
        for line in report(one, results):
            typer.echo(line)
    path = write_claims(results)
    typer.echo(f"claims table: {path}")


def merge_command(
    name: str = typer.Argument(..., help="The study."),
    other: Path = typer.Argument(..., help="Another machine's ledger folder of the same study."),
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
) -> None:
    """Merge another ledger into this one by union; a clash is refused before anything is written."""
    from serlfd_cli.studies.run import ledger_for
    from serlfd_cli.studies.schema import load_study, study_path

    study = load_study(study_path(name))
    added, same = ledger_for(study, results).merge(other)
    typer.echo(f"{name}: {added} runs added, {same} already here")


def import_command(
    name: str = typer.Argument(..., help="The study."),
    histories: Path = typer.Argument(..., help="A histories CSV (load_histories' long form)."),
    results: Path = typer.Option(Path("results"), help=RESULTS_HELP),
    rename: list[str] = typer.Option(
        [], help="old=new: a run label of the file that the study names otherwise (repeatable)."
    ),
) -> None:
    """Bring finished runs from a histories file (made before ledgers existed) into the ledger."""
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.studies.run import import_histories

    pairs = dict(item.split("=", 1) for item in rename if "=" in item)
    if len(pairs) != len(rename):
        raise SerlfdError(f"give old=new, got {rename!r}", field="--rename")
    added, left = import_histories(name, histories, results, pairs)
    typer.echo(f"{name}: {added} runs added; {left} of the study's runs are still missing")


def register(app: typer.Typer) -> None:
    study = typer.Typer(
        help="The paper's claims as studies: plans in studies/, ledgers in results/<study>/.",
        no_args_is_help=True,
    )
    study.command("list")(list_command)
    study.command("run")(run_command)
    study.command("status")(status_command)
    study.command("verify")(verify_command)
    study.command("report")(report_command)
    study.command("merge")(merge_command)
    study.command("import")(import_command)
    app.add_typer(study, name="study")
