"""The `serlfd` command line: collect (alias collect-demos), train, ablate, plot, runs, view."""

from __future__ import annotations

import contextlib
import os
import shlex
import sys
from pathlib import Path

import typer

from serlfd_cli.agents.registry import agent_help, default_agent
from serlfd_cli.completion import (
    complete_agent,
    complete_domain,
    complete_profile,
    complete_variant,
    complete_variants,
)
from serlfd_cli.envs.registry import DOMAINS, domain_names_help, one_of
from serlfd_cli.errors import SerlfdError, one_line
from serlfd_cli.studies.commands import EPISODES_HELP
from serlfd_cli.variants import PAPER_VARIANTS, VARIANTS

DEFAULT_PROFILE = "quick"  # train's and ablate's: a 2-core CPU budget (paper: the paper's)
PROFILE_HELP = (
    "Recipe profile: smoke (seconds, a check that it runs), quick (the default: a 2-core CPU "
    "budget) or paper (the paper's budget)."
)
NAMES_WIDTH = 24  # the help's option column: the names, and the value's kind where it fits


def _domains_help() -> str:
    """The --domain help: every registered name, and the short names `serlfd runs` shows."""
    return f"Domain: {domain_names_help()}."


def _agents_help() -> str:
    """The --agent help: the agents and each domain's own (what runs when none is given)."""
    own: dict[str, list[str]] = {}
    for name in DOMAINS:
        with contextlib.suppress(SerlfdError):  # a user's domain no agent fits
            own.setdefault(default_agent(name), []).append(name)
    defaults = "; ".join(f"{agent} for {one_of(names)}" for agent, names in own.items())
    return f"Agent: {agent_help()}, one that fits the domain's actions. Default: {defaults}."


app = typer.Typer(
    name="serlfd",
    help="Reproduce SERLfD (AAAI 2024): collect demonstrations, train, ablate and plot, every seed tracked.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, PowerShell)
)


NUMERICS_HELP = (
    "Kernels: portable (the default: the same bits on any x86-64 CPU with AVX2 and FMA, one "
    "thread per run) or native (the CPU's fastest kernels, and bf16's matrix units). Also "
    "$SERLFD_NUMERICS."
)


@app.callback()
def _root(
    numerics: str = typer.Option(
        "portable", "--numerics", help=NUMERICS_HELP, metavar="portable|native"
    ),
) -> None:
    """Reproduce SERLfD (AAAI 2024): collect demonstrations, train, ablate and plot, every seed
    tracked."""
    # main() has already started the command again under $SERLFD_NUMERICS when it differed.


def _numerics_from_argv(argv: list[str]) -> str | None:
    """The value of a ``--numerics`` given before the command, checked; None when not given."""
    from serlfd_cli.system.numerics import check_mode

    for i, arg in enumerate(argv):
        if not arg.startswith("-"):
            return None  # the command's own arguments follow
        if arg == "--numerics":
            if i + 1 >= len(argv):
                raise SerlfdError("needs a value: portable or native", field="--numerics")
            return check_mode(argv[i + 1])
        if arg.startswith("--numerics="):
            return check_mode(arg.partition("=")[2])
    return None


def _apply_numerics_flag() -> None:
    """``serlfd --numerics M ...``: the libraries read their settings when they load, so a mode
    other than the one this process started with starts the command again with
    ``$SERLFD_NUMERICS`` set (the argument stays, and then agrees)."""
    from serlfd_cli.system import numerics

    wanted = _numerics_from_argv(sys.argv[1:])
    if wanted is None or wanted == numerics.mode():
        return
    os.environ[numerics.MODE_ENV] = wanted
    sys.stdout.flush()
    os.execv(sys.executable, [sys.executable, "-m", "serlfd_cli.cli", *sys.argv[1:]])


def _register() -> None:
    from serlfd_cli.demos.collect import check_demos, collect_demos
    from serlfd_cli.demos.collector import KEYMAP_HELP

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
        help=_domains_help() + " Default with --recipe: the recipe's.",
        autocompletion=complete_domain,
    ),
    agent: str | None = typer.Option(
        None,
        help=_agents_help(),
        autocompletion=complete_agent,
        show_default=False,
    ),
    variant: str = typer.Option(
        "se",
        help=f"Variant: {one_of(list(VARIANTS))}.",
        autocompletion=complete_variant,
    ),
    seed: int = typer.Option(777, help="Seed of the run's one generator."),
    profile: str = typer.Option(
        DEFAULT_PROFILE, help=PROFILE_HELP, autocompletion=complete_profile
    ),
    episodes: int | None = typer.Option(None, help="Override train.episodes."),
    recipe: Path | None = typer.Option(
        None, help="Recipe YAML (default: recipes/<domain>_<agent>.yaml)."
    ),
    set_: list[str] = typer.Option(
        [],
        "--set",
        metavar="<key=value>",
        help="Override a recipe field: --set train.batch_size=128 (repeatable).",
        show_default=False,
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
    """Train one seed of one variant (Algorithm 1) with a live progress bar.

    Recipe: recipes/<domain>_<agent>.yaml (or --recipe), then its profile, then every --set."""
    from serlfd_cli.envs import domain_name
    from serlfd_cli.grid.runner import RunOptions, run_training, sigterm_as_interrupt
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    common = dict(device=device, threads=threads, tracking_uri=tracking_uri, track=track)
    if resume is not None:
        with sigterm_as_interrupt():
            run_training(None, None, seed, profile, results, RunOptions(resume=resume, **common))
        return
    if domain is None and recipe is None:
        raise SerlfdError("give --domain (or --recipe FILE, or --resume RUN)", field="--domain")
    domain = None if domain is None else domain_name(domain, "--domain")
    path = recipe if recipe is not None else recipe_path(domain, agent)
    overrides = list(set_) + ([f"train.episodes={episodes}"] if episodes is not None else [])
    loaded = load_recipe(path, profile=profile, overrides=overrides)
    wanted = (domain or loaded.domain, agent or loaded.agent)
    if recipe is not None and (loaded.domain, loaded.agent) != wanted:
        raise SerlfdError(
            f"recipe is for {loaded.domain}/{loaded.agent}, not {'/'.join(wanted)}",
            path=path,
            field="domain",
        )
    if demos is not None:
        from serlfd_cli.demos.format import load_demos

        load_demos(demos, expected_domain=loaded.domain)  # a bad folder: one line, nothing written
    with sigterm_as_interrupt():
        options = RunOptions(label=label, demos=demos, **common)
        run_training(loaded, get_variant(variant, "--variant"), seed, profile, results, options)


def _register_tracking() -> None:
    from serlfd_cli.tracking.runs import runs_command, sync_command, view_command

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
    from serlfd_cli.demos.minari import export_demos_command, import_demos_command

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
    from serlfd_cli.plots.commands import (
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
    from serlfd_cli.studies.commands import register

    register(app)


_register_studies()


@app.command()
def prune(
    results: Path = typer.Option(Path("results"), help="Results folder (its runs/ and mlflow.db)."),
    tracking_uri: str | None = typer.Option(None, help="MLflow tracking URI."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Only list what would be freed."),
    keep_final: bool = typer.Option(
        False, "--keep-final", help="Keep each run's last checkpoint; remove only its fallback."
    ),
) -> None:
    """Free the disk that finished runs' checkpoints take, once each run is FINISHED in the
    store (and in its study's ledger); a run in progress, unfinished or unrecorded is kept."""
    from serlfd_cli.studies.prune import plan, prune
    from serlfd_cli.system.files import size_text

    folders = plan(results, tracking_uri, keep_final)
    for folder in folders:
        if folder.files:
            files = ", ".join(f"{p.name} {size_text(p.stat().st_size)}" for p in folder.files)
            typer.echo(f"{'would free' if dry_run else 'freeing'} {folder.run_dir}: {files}")
        else:
            typer.echo(f"kept {folder.run_dir}: {folder.kept}")
    total = sum(f.size for f in folders)
    if dry_run:
        typer.echo(
            f"{size_text(total)} in {sum(bool(f.files) for f in folders)} runs would be freed"
        )
    else:
        typer.echo(f"freed {size_text(prune(folders))}")


@app.command("eval")
def eval_command(
    run: Path = typer.Argument(
        ..., help="A finished run folder (results/runs/...).", metavar="RUN"
    ),
    episodes: int = typer.Option(10, help="Episodes of the deterministic policy."),
    seed: int | None = typer.Option(
        None, help="Seed of the episodes' starts (default: the run's seed + 100,000: unseen)."
    ),
    record: bool = typer.Option(
        False, "--record", help="Also write a Rerun recording of every step (serlfd view FILE)."
    ),
    results: Path = typer.Option(Path("results"), help="Results folder (its mlflow.db)."),
    tracking_uri: str | None = typer.Option(None, help="MLflow tracking URI."),
    track: bool = typer.Option(True, help="Log the eval_* metrics to the run in MLflow."),
) -> None:
    """Evaluate a trained agent: its greedy policy (with the SE-Net's u in the state for +SE)
    for N episodes on fresh seeds; prints mean ± std score and success rate, and logs them."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from serlfd_cli.grid.evaluate import evaluate, log_evaluation

    if seed is not None:
        from serlfd_cli.seeding import check_seed  # (torch: loaded only when a command needs it)

        check_seed(seed)
    console = Console(stderr=True)
    console.print(f"evaluating {run}: {episodes} episodes, greedy policy", highlight=False)
    columns = [
        TextColumn("eval"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[s]}"),
    ]
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("eval", total=episodes, s="")
        result = evaluate(
            run,
            episodes,
            seed,
            record,
            progress=lambda i, score: bar.update(task, completed=i, s=f"score {score:.1f}"),
        )
    where = log_evaluation(result, results, tracking_uri) if track else None
    n = result.episodes
    out = Console(highlight=False)

    def say(text: str) -> None:  # word-wrapped on a terminal, one line each into a pipe
        out.print(text, soft_wrap=not out.is_terminal, markup=False)

    say(
        f"{result.panel} {result.label}, trained on seed {result.run_seed}, evaluated on seed "
        f"{result.seed}: {n} episode{'s' if n != 1 else ''}, score {result.mean:.2f} ± "
        f"{result.std:.2f}, success rate {result.success_rate:.0%}"
    )
    if where:
        say(f"logged as eval_score_mean, eval_score_std, eval_success_rate to {where}")
    if result.recording is not None:
        say(f"recording: {result.recording} (serlfd view {result.recording})")


@app.command()
def verify(
    run: Path = typer.Argument(..., help="A run folder (results/runs/...).", metavar="RUN"),
    episodes: str = typer.Option("10", help=EPISODES_HELP, metavar="K|all"),
    results: Path = typer.Option(Path("results"), help="Results folder (its mlflow.db)."),
    tracking_uri: str | None = typer.Option(None, help="MLflow tracking URI."),
) -> None:
    """Rerun one tracked run's seed (its first K episodes, in a temporary folder) and compare its
    history with the MLflow store's bit for bit: exit 0 only when identical. For a study's
    ledger: serlfd study verify."""
    from serlfd_cli.studies.verify import parse_episodes, say_verdict, verify_run

    verdict = verify_run(run, results, tracking_uri, parse_episodes(episodes))
    say_verdict(verdict, typer.echo)
    if not verdict.identical:
        raise typer.Exit(1)


@app.command()
def ablate(
    domain: str = typer.Option(..., help=_domains_help(), autocompletion=complete_domain),
    agent: str | None = typer.Option(
        None, help=_agents_help(), autocompletion=complete_agent, show_default=False
    ),
    variants: str = typer.Option(
        "all",
        help="Comma-separated variants, all (every one), or paper (the five of the paper's Fig. 3: "
        f"{', '.join(PAPER_VARIANTS)}).",
        autocompletion=complete_variants,
    ),
    seeds: str = typer.Option("777,92,450", help="Comma-separated seeds."),
    profile: str = typer.Option(
        DEFAULT_PROFILE, help=PROFILE_HELP, autocompletion=complete_profile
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
        [],
        "--set",
        metavar="<key=value>",
        help="Override a recipe field for every run of the grid (repeatable).",
        show_default=False,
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

    from serlfd_cli.envs import domain_name
    from serlfd_cli.grid.ablate import ablate as run_grid
    from serlfd_cli.grid.progress import GridProgress

    domain = domain_name(domain, "--domain")
    agent = default_agent(domain) if agent is None else agent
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


def _options_panel(*, name, params, ctx, markup_mode, console) -> None:
    """typer's options panel, laid out to read at 80 columns: each option's names (its
    ``--no-`` form on a line of its own) and the kind of value it takes (none for a flag) in a
    narrow column, the help and the default in the rest, nothing cut."""
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text
    from typer import rich_utils as ru
    from typer.core import TyperArgument

    if not params:
        return
    table = Table(show_header=False, box=None, expand=True, padding=(0, 1), pad_edge=False)
    required = any(param.required for param in params)
    if required:
        table.add_column(no_wrap=True, width=1)
    table.add_column(no_wrap=True, max_width=NAMES_WIDTH)
    table.add_column(ratio=1, overflow="fold")
    for param in params:
        if isinstance(param, TyperArgument):
            names = param.display_name_raw + ("..." if param.nargs != 1 else "")
            kind = "" if param.nargs != 1 else param.display_type_rich(ctx=ctx) or ""
        else:
            longs = [o for o in param.opts if o.startswith("--")]
            names = ", ".join(longs + [o for o in param.opts if o not in longs])
            flag = getattr(param, "is_flag", False)
            kind = "" if flag else param.display_type_rich(ctx=ctx) or ""
        kind = kind.replace(" range>", ">")  # <int range> [x>=1]: the range says it
        limits = param._get_number_range_help_str()
        kind += f" [{limits}]" if limits else ""
        kind = kind.strip()
        text = ru.highlighter(Text(names))
        if kind:
            gap = " " if len(names) + 1 + len(kind) <= NAMES_WIDTH else "\n  "
            text.append(gap + kind, style=ru.STYLE_TYPES)
        for negative in getattr(param, "secondary_opts", ()):
            text.append("\n")
            text.append_text(ru.negative_highlighter(Text(negative)))
        help_ = ru._get_parameter_help(param=param, ctx=ctx, markup_mode=markup_mode)
        parts = list(getattr(help_, "renderables", ()))
        if parts and all(isinstance(part, Text) for part in parts):
            help_ = Text(" ").join(parts)  # the default right after the help, not in a column
            help_.overflow = "fold"  # a long path breaks, never ends in "…"
        row = [text, help_]
        if required:
            mark = ru.REQUIRED_SHORT_STRING if param.required else ""
            row.insert(0, Text(mark, style=ru.STYLE_REQUIRED_SHORT))
        table.add_row(*row)
    console.print(
        Panel(
            table,
            border_style=ru.STYLE_OPTIONS_PANEL_BORDER,
            title=name,
            title_align=ru.ALIGN_OPTIONS_PANEL,
        )
    )


def _paragraphs(paragraphs: list[str], markup_mode) -> str:
    """A command's help after its first line: each paragraph's lines joined into one (typer
    keeps the docstring's line breaks there, which a narrow terminal then breaks again); a
    ``\\b`` paragraph (the collector's key table) stays as it is written."""
    joined = [p if p.startswith("\b") else " ".join(p.split()) for p in paragraphs]
    return "\n\n".join(joined)


def _compact_help() -> None:
    """Every command's --help uses ``_options_panel`` and ``_paragraphs``; installed on the
    first help shown, so that a command (or a TAB press of the shell completion) that shows
    none never imports typer's rich help."""
    from typer import core

    def installed(original):
        def format_help(self, ctx, formatter):
            from typer import rich_utils

            rich_utils._print_options_panel = _options_panel
            rich_utils._fix_linebreaks = _paragraphs
            return original(self, ctx, formatter)

        return format_help

    for cls in (core.TyperCommand, core.TyperGroup):
        if not getattr(cls.format_help, "_serlfd", False):
            cls.format_help = installed(cls.format_help)
            cls.format_help._serlfd = True


_compact_help()


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2, never a traceback.

    A bare ``serlfd`` (or ``serlfd plot``) prints its help and exits 0; MLflow's INFO lines
    (creating a store's tables) stay off the terminal unless MLFLOW_LOGGING_LEVEL asks for them."""
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # read when mlflow is imported
    try:
        _apply_numerics_flag()
        code = app(standalone_mode=False)  # a typer.Exit(n) comes back as n here
        if isinstance(code, int) and not isinstance(code, bool) and code:
            sys.exit(code)
    except SerlfdError as err:
        typer.echo(f"error: {err.line()}", err=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except OSError as exc:  # a full disk anywhere (a spool, a recording): one line, never a trace
        import errno

        if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        typer.echo(
            f"error: {where}no space left on the device; what was written before is kept: free "
            "space and run the command again to resume",
            err=True,
        )
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(1)
    except typer.TyperException as exc:  # usage errors (typer 0.29 vendors click): one line, exit 2
        if type(exc).__name__ == "NoArgsIsHelpError":  # the help is printed: nothing went wrong
            sys.exit(0)
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        typer.echo(f"error: {one_line(message)}", err=True)
        sys.exit(getattr(exc, "exit_code", 2))
    except Exception as exc:
        from serlfd_cli.grid.signals import GridInterrupted

        if isinstance(exc, GridInterrupted):  # what ran, what finished, how to resume
            typer.echo(exc.line(), err=True)
            sys.exit(exc.exit_code)
        if type(exc).__module__.split(".")[0] != "mlflow":
            raise
        # The store failed a call the command could not do without: one line, never a traceback.
        from serlfd_cli.tracking.mlflow import reason

        typer.echo(f"error: the MLflow tracking store failed ({one_line(reason(exc))})", err=True)
        sys.exit(2)


if __name__ == "__main__":  # `python -m serlfd_cli.cli`: how --numerics starts the command again
    main()
