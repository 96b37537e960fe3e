"""The `serlfd` command line: collect (alias collect-demos), train, ablate, plot, runs, view."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from serlfd_cli.agents.registry import agent_help
from serlfd_cli.completion import (
    complete_agent,
    complete_domain,
    complete_profile,
    complete_variant,
    complete_variants,
)
from serlfd_cli.envs.registry import domain_help
from serlfd_cli.errors import SerlfdError, one_line

app = typer.Typer(
    name="serlfd",
    help="Reproduce SERLfD (AAAI 2024): collect demonstrations, train, ablate and plot, every seed tracked.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, PowerShell)
)


def _register() -> None:
    from serlfd_cli.collect import KEYMAP_HELP, check_demos, collect_demos

    collect_help = (
        "Record demonstrations by keyboard while you watch the scene: the Pacman maze or a map "
        "of the robot table in this terminal (--view), optionally the camera in a live Rerun "
        "viewer or the 3-D pybullet window (--frontend gui).\n\n" + KEYMAP_HELP
    )
    app.command("collect", help=collect_help)(collect_demos)
    app.command("collect-demos", help="The same as collect.\n\n" + KEYMAP_HELP)(collect_demos)
    app.command("check-demos")(check_demos)


_register()


@app.command()
def train(
    domain: str = typer.Option(
        None,
        help=f"Domain: {domain_help()}.",
        autocompletion=complete_domain,
    ),
    agent: str = typer.Option(
        "td3",
        help=f"Agent: {agent_help()}, one that fits the domain's actions.",
        autocompletion=complete_agent,
    ),
    variant: str = typer.Option(
        "se",
        help="Variant: rlfd, se, se-nu, se-nrs or gan-gcl.",
        autocompletion=complete_variant,
    ),
    seed: int = typer.Option(777, help="Seed of the run's one generator."),
    profile: str = typer.Option(
        "paper",
        help="Recipe profile: smoke (seconds), quick or paper.",
        autocompletion=complete_profile,
    ),
    episodes: int | None = typer.Option(None, help="Override train.episodes."),
    recipe: Path | None = typer.Option(
        None, help="Recipe YAML (default: recipes/<domain>_<agent>.yaml)."
    ),
    set_: list[str] = typer.Option(
        [], "--set", help="Override a recipe field: --set train.batch_size=128 (repeatable)."
    ),
    device: str = typer.Option("cpu", help="Torch device: cpu, cuda or cuda:N."),
    threads: int | None = typer.Option(None, help="Torch CPU threads (default: torch's choice)."),
    results: Path = typer.Option(
        Path("results"), help="Results folder: mlflow.db, run folders under runs/."
    ),
    tracking_uri: str | None = typer.Option(
        None,
        help="MLflow tracking URI (default: MLFLOW_TRACKING_URI, else sqlite:///<results>/mlflow.db).",
    ),
    track: bool = typer.Option(
        True, help="Log to MLflow (--no-track: only checkpoints and recordings)."
    ),
    resume: str | None = typer.Option(
        None,
        help="Continue a killed run: its MLflow run id (or prefix, or name) or its run folder.",
    ),
    label: str | None = typer.Option(
        None, help="Group the run under this name instead of the variant's (e.g. se-frozen)."
    ),
    demos: Path | None = typer.Option(
        None,
        help="Folder of demonstrations (default: demos/<domain>), e.g. one written by import-demos.",
    ),
) -> None:
    """Train one seed of one variant (Algorithm 1) with a live progress bar."""
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.runner import run_training, sigterm_as_interrupt
    from serlfd_cli.variants import get_variant

    common = dict(device=device, threads=threads, tracking_uri=tracking_uri, track=track)
    if resume is not None:
        with sigterm_as_interrupt():
            run_training(None, None, seed, profile, results, resume=resume, **common)
        return
    if domain is None:
        raise SerlfdError("give --domain (or --resume RUN)", field="--domain")
    path = recipe if recipe is not None else recipe_path(domain, agent)
    overrides = list(set_) + ([f"train.episodes={episodes}"] if episodes is not None else [])
    loaded = load_recipe(path, profile=profile, overrides=overrides)
    if recipe is not None and (loaded.domain != domain or loaded.agent != agent):
        raise SerlfdError(
            f"recipe is for {loaded.domain}/{loaded.agent}, not {domain}/{agent}",
            path=path,
            field="domain",
        )
    if demos is not None:
        from serlfd_cli.demos import load_demos

        load_demos(demos, expected_domain=loaded.domain)  # a bad folder: one line, nothing written
    with sigterm_as_interrupt():
        run_training(
            loaded, get_variant(variant), seed, profile, results, label=label, demos=demos, **common
        )


def _register_tracking() -> None:
    from serlfd_cli.runs import runs_command, sync_command, view_command

    app.command(
        "runs",
        help="List tracked runs (domain, agent, variant, seed, episodes, final score, status).",
    )(runs_command)
    app.command("view", help="Open a run's Rerun recording (or print its path and the command).")(
        view_command
    )
    app.command(
        "sync",
        help="Send what a run could not send to its tracking store (kept in its run folder's "
        "spool while the store did not answer), in order, without duplicates.",
    )(sync_command)


_register_tracking()


def _register_demo_io() -> None:
    from serlfd_cli.minari_io import export_demos_command, import_demos_command

    app.command(
        "export-demos",
        help="Write a demo folder as a Minari dataset (the offline-RL standard format).",
    )(export_demos_command)
    app.command(
        "import-demos",
        help="Write a Minari dataset as a demo folder, to train on it (train --demos DIR).",
    )(import_demos_command)


_register_demo_io()


def _register_plots() -> None:
    from serlfd_cli.plots.cli import (
        curves_command,
        diagnostics_command,
        explain_command,
        table_command,
    )

    plot = typer.Typer(
        help="Regenerate the paper's figures and table from tracked runs.", no_args_is_help=True
    )
    plot.command(
        "curves",
        help="Learning curves: one panel per (domain, agent), one curve per variant, mean and std (or --minmax) over seeds.",
    )(curves_command)
    plot.command(
        "diagnostics",
        help="SE-Net diagnostics over episodes (held-out discriminator, logit parts, shaping, |u|, explanation accuracy): one figure per (domain, agent), mean and std over seeds per group of runs.",
    )(diagnostics_command)
    plot.command(
        "table",
        help="Final scores per (domain, agent, variant): mean, std, IQM, 95% bootstrap CI, beside the paper's.",
    )(table_command)
    plot.command(
        "explain",
        help="The self-explanation figure of one recorded episode: frames, p column, u column.",
    )(explain_command)
    app.add_typer(plot, name="plot")


_register_plots()


def _register_studies() -> None:
    from serlfd_cli.studies.cli import register

    register(app)


_register_studies()


@app.command()
def ablate(
    domain: str = typer.Option(..., help="Domain short name.", autocompletion=complete_domain),
    agent: str = typer.Option("td3", help=f"Agent: {agent_help()}.", autocompletion=complete_agent),
    variants: str = typer.Option(
        "all",
        help="Comma-separated variants, or all (rlfd, se, se-nu, se-nrs, gan-gcl).",
        autocompletion=complete_variants,
    ),
    seeds: str = typer.Option("777,92,450", help="Comma-separated seeds."),
    profile: str = typer.Option(
        "quick", help="Recipe profile: smoke, quick or paper.", autocompletion=complete_profile
    ),
    workers: int | None = typer.Option(
        None, help="Parallel runs (default: one per core; torch threads = cores / workers)."
    ),
    executor: str = typer.Option("process", help="process (a local pool) or ray."),
    ray_address: str | None = typer.Option(
        None, help="Ray cluster address (default: start a local Ray instance)."
    ),
    results: Path = typer.Option(Path("results"), help="Results folder."),
    tracking_uri: str | None = typer.Option(
        None,
        help="MLflow tracking URI (default: MLFLOW_TRACKING_URI, else sqlite:///<results>/mlflow.db).",
    ),
    set_: list[str] = typer.Option(
        [], "--set", help="Override a recipe field for every run of the grid (repeatable)."
    ),
    device: str = typer.Option("cpu", help="Torch device for every run."),
    label: str | None = typer.Option(
        None,
        help="Group the runs under this name instead of the variant's (figures, tables, resume): "
        "e.g. --variants se --set senet.updates_per_episode=0 --label se-frozen; with several "
        "variants put {variant} in it.",
    ),
    progress_every: int | None = typer.Option(
        None,
        help="Outside a terminal: a progress line per run every N episodes (default: a tenth of a run).",
    ),
) -> None:
    """Run the ablation grid (variants x seeds) as tracked runs under one parent run; idempotent.

    Progress: a live table in a terminal, a line per run every --progress-every episodes
    elsewhere, a summary table at the end."""
    from rich.console import Console

    from serlfd_cli.ablate import ablate as run_grid
    from serlfd_cli.progress import GridProgress

    console = Console(stderr=True)
    reporter = GridProgress(console, title=f"{domain}/{agent}", every=progress_every)
    out = run_grid(
        domain,
        agent,
        variants,
        seeds,
        profile,
        results,
        workers,
        executor,
        ray_address,
        tracking_uri,
        tuple(set_),
        device,
        label=label,
        command=shlex.join(["serlfd", *sys.argv[1:]]),
        progress=reporter,
    )
    console.print(
        f"ablation {domain}/{agent}: {len(out['ran'])} ran, {len(out['skipped'])} skipped; parent run {out['parent_run_id']}"
    )


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2, never a traceback."""
    try:
        app(standalone_mode=False)
    except SerlfdError as err:
        typer.echo(f"error: {err.line()}", err=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(1)
    except typer.TyperException as exc:  # usage errors (typer 0.29 vendors click): one line, exit 2
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        typer.echo(f"error: {one_line(message)}", err=True)
        sys.exit(getattr(exc, "exit_code", 2))
    except Exception as exc:
        from serlfd_cli.grid_signals import GridInterrupted

        if isinstance(exc, GridInterrupted):  # what ran, what finished, how to resume
            typer.echo(exc.line(), err=True)
            sys.exit(exc.exit_code)
        if type(exc).__module__.split(".")[0] != "mlflow":
            raise
        # The store failed a call the command could not do without: one line, never a traceback.
        from serlfd_cli.tracking.mlflow import reason

        typer.echo(f"error: the MLflow tracking store failed ({one_line(reason(exc))})", err=True)
        sys.exit(2)
