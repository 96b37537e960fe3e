"""What many test files share: the `serlfd` command (as a subprocess and in-process), the smoke
recipe, and one torch thread per test (the tests run on 2 cores; one thread is the fastest there
and keeps CPU results independent of the machine's thread count); and the session-wide report of
how many fuzz examples ran, and with what outcome (see fuzzing.py)."""

from __future__ import annotations  # noqa: I001  (serlfd_cli first, see below)

# First of all: serlfd's numerics settings are read when numpy and torch load.
import serlfd_cli  # noqa: F401

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).parent))
import fuzzing  # noqa: E402

# The real `serlfd` console script, as a command line for subprocess / pty tests.
from terminal_session import CLI as SERLFD  # noqa: E402

# `serlfd train` of one short seed: the smoke profile, one thread, nothing tracked.
SMOKE_TRAIN = ["train", "--profile", "smoke", "--threads", "1", "--no-track"]


@pytest.fixture(autouse=True)
def _one_torch_thread():
    torch.set_num_threads(1)


@pytest.fixture
def serlfd_command() -> list[str]:
    """The `serlfd` command line, for a subprocess or a pseudo-terminal (add the arguments)."""
    return list(SERLFD)


@pytest.fixture
def serlfd():
    """``serlfd(*args, timeout=300, **kwargs)``: run the CLI in a subprocess, output captured."""

    def run(*args, timeout: float = 300, **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*SERLFD, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kwargs
        )

    return run


@pytest.fixture
def smoke_train() -> list[str]:
    """The arguments of `serlfd train` for one short seed (add --domain and the rest)."""
    return list(SMOKE_TRAIN)


@pytest.fixture
def cli():
    """``cli(*args)``: invoke the CLI in this process (so that what a test registers is seen)."""
    from serlfd_cli.cli import app

    def invoke(*args):
        return CliRunner().invoke(app, [str(a) for a in args])

    return invoke


def resumed_beside(domain: str, agent: str, variant_name: str, seed: int, stop_at: int):
    """(a trainer run uninterrupted to episode ``stop_at``, one resumed from its checkpoint
    there): the smoke profile of the domain's recipe, as the variant runs it; step both on and
    compare."""
    import io

    from serlfd_cli.algorithm.loop import Trainer
    from serlfd_cli.grid.checkpoints import plain_state
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import for_variant, get_variant

    variant = get_variant(variant_name)
    overrides = [f"train.episodes={stop_at + 10}", "tracking.rerun_every=0"]
    recipe = load_recipe(recipe_path(domain, agent), profile="smoke", overrides=overrides)
    recipe = for_variant(recipe, variant, None)
    uninterrupted = Trainer(recipe, variant, seed)
    uninterrupted.setup()
    while uninterrupted.episode < stop_at:
        uninterrupted.train_episode()
    checkpoint = io.BytesIO()
    torch.save(plain_state(uninterrupted.state_dict()), checkpoint)
    checkpoint.seek(0)
    resumed = Trainer(recipe, variant, seed)
    resumed.load_state_dict(torch.load(checkpoint, weights_only=True))
    return uninterrupted, resumed


@pytest.fixture
def smoke_recipe():
    """``smoke_recipe(domain, agent, *overrides)``: the smoke profile, without Rerun recording."""
    from serlfd_cli.recipes import load_recipe, recipe_path

    def load(domain: str = "robot-push-simple", agent: str = "td3", *overrides: str):
        return load_recipe(
            recipe_path(domain, agent),
            profile="smoke",
            overrides=["tracking.rerun_every=0", *overrides],
        )

    return load


# --------------------------------------------------------------------------------------------------
# Fuzzing: how many examples ran, and with what outcome

_OUTCOMES: dict[str, str] = {}


def pytest_runtest_logreport(report) -> None:
    if "fuzz" in report.keywords and (report.when == "call" or report.outcome != "passed"):
        _OUTCOMES[report.nodeid] = report.outcome


def pytest_terminal_summary(terminalreporter) -> None:
    if not fuzzing.TRIED:
        return
    counts = ", ".join(f"{target} {n:,}" for target, n in sorted(fuzzing.TRIED.items()))
    failed = sorted(node for node, outcome in _OUTCOMES.items() if outcome == "failed")
    outcome = (
        f"{len(failed)} of {len(_OUTCOMES)} property tests FAILED ({', '.join(failed)}); "
        "hypothesis printed the falsifying example above"
        if failed
        else f"all {len(_OUTCOMES)} property tests passed"
    )
    terminalreporter.write_line(
        f"fuzz: {sum(fuzzing.TRIED.values()):,} examples ({counts}); {outcome}"
    )


# --------------------------------------------------------------------------------------------------
# Order: the files with the longest tests first, so that `make test`'s workers (pytest-xdist hands
# tests out in this order) end together, instead of one finishing a two-minute fault test alone.

HEAVY_FIRST = (
    "test_tracking_server.py",
    "test_bench.py",
    "test_faults.py",
    "test_studies.py",
    "test_resume.py",
    "test_ablate.py",
    "test_progress.py",
)


def pytest_collection_modifyitems(items) -> None:
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
