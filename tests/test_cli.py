"""A newcomer's first commands, through the real `serlfd` (issue 26): one name per domain, the
domain's own agent, one default profile, recipe errors that blame the input that is wrong, the
help at 80 columns, a bare `serlfd`, and a crafted checkpoint refused.

Every test runs the console script in a subprocess (or on a pseudo-terminal of 80 x 24, read back
through a terminal emulator), and none trains more than a smoke run.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest
import torch
from terminal_session import CLI, PtySession

from serlfd_cli.envs import DOMAINS
from serlfd_cli.recipes import RECIPES_DIR, recipe_path

ROOT = Path(__file__).resolve().parents[1]
# what `serlfd runs` prints for each domain in its 80-column table (its short name)
RUNS_NAMES = {spec.name: spec.label for spec in DOMAINS.values()}


def run(*args, cwd: Path | None = None, env: dict | None = None, timeout: float = 300):
    child = {**os.environ, "COLUMNS": "80", "MLFLOW_TRACKING_URI": "", **(env or {})}
    child.pop("MLFLOW_LOGGING_LEVEL", None)
    return subprocess.run(
        [*CLI, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd or ROOT,
        env=child,
        stdin=subprocess.DEVNULL,
    )


def error_line(proc) -> str:
    """The one line `serlfd` prints for bad input (exit 2, nothing else on stderr)."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def copy_recipe(tmp_path: Path, **replace: str) -> Path:
    text = (RECIPES_DIR / "robot-push-simple_td3.yaml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "copied.yaml"
    path.write_text(text)
    return path


# --- recipes: the file on its own, then the profile, then --set ------------------------------------


def test_a_bad_field_the_smoke_profile_overrides_is_still_refused(tmp_path):
    bad = copy_recipe(tmp_path, **{"  batch_size: 64": "  batch_size: sixty-four"})
    line = error_line(run("train", "--recipe", bad, "--profile", "smoke", "--no-track"))
    assert f"{bad}: field 'train.batch_size':" in line and "valid integer" in line
    # two broken fields: both are named
    two = copy_recipe(
        tmp_path,
        **{"  batch_size: 64": "  batch_size: sixty-four", "  episodes: 3000": "  episodes: -3"},
    )
    line = error_line(run("train", "--recipe", two, "--profile", "smoke", "--no-track"))
    assert "train.batch_size" in line and "train.episodes" in line


def test_a_bad_set_names_the_flag_and_its_value_not_the_shipped_recipe():
    line = error_line(
        run("train", "--domain", "robot-push-simple", "--set", "train.batch_size=abc")
    )
    assert line.startswith("error: --set: train.batch_size=abc: ")
    assert "yaml" not in line  # the shipped recipe is fine: it is not blamed
    both = error_line(
        run(
            "train",
            "--domain",
            "robot-push-simple",
            *("--set", "train.batch_size=abc", "--set", "replay.gamma=2", "--set", "train.x=1"),
        )
    )
    assert "train.batch_size=abc" in both and "replay.gamma=2" in both
    assert "train.x=1: no such field" in both


# --- one name per domain, the domain's own agent, one default profile ------------------------------


@pytest.mark.parametrize("name", sorted(RUNS_NAMES))
def test_train_takes_every_name_serlfd_runs_prints(name):
    """The short name of the runs table, the name and the env id reach the domain's recipe: the
    recipe loads (the --set error below comes from it), whichever name was given."""
    spec = DOMAINS[name]
    for given in (RUNS_NAMES[name], spec.name, spec.env_id):
        line = error_line(run("train", "--domain", given, "--set", "train.batch_size=abc"))
        assert "--set" in line, (given, line)


def test_pacman_gets_its_own_agent_and_the_wordings_agree():
    line = error_line(run("train", "--domain", "pacman", "--set", "train.batch_size=abc"))
    assert "no recipe" not in line and "--set" in line
    assert recipe_path("pacman") == RECIPES_DIR / "pacman_sql.yaml"
    # an unknown domain: the same line from train, ablate and collect
    lines = {
        cmd: error_line(run(cmd, "--domain", "atari")).split("error: ", 1)[1]
        for cmd in ("train", "ablate", "collect")
    }
    assert len(set(lines.values())) == 1, lines
    assert lines["train"].startswith("--domain: unknown domain 'atari'; choose from ")
    assert "robot-push-simple" in lines["train"]


def test_train_and_ablate_default_to_quick_and_say_so():
    for cmd in ("train", "ablate"):
        proc = run(cmd, "--help")
        assert proc.returncode == 0
        text = " ".join(proc.stdout.split())
        assert "[default: quick]" in text, cmd
        assert "quick (the default" in text, cmd
        assert "push-simple" in text and "sql for pacman" in text, cmd


# --- the first commands: bare serlfd, the help at 80 columns ---------------------------------------


@pytest.mark.parametrize("args", [[], ["plot"], ["study"]])
def test_a_bare_command_prints_its_help_and_exits_0(args):
    proc = run(*args)
    assert proc.returncode == 0, proc.stderr
    assert "Usage: serlfd" in proc.stdout and "error" not in proc.stderr


HELPS = [
    [],
    ["train"],
    ["ablate"],
    ["collect"],
    ["check-demos"],
    ["runs"],
    ["view"],
    ["plot", "curves"],
    ["plot", "diagnostics"],
    ["plot", "table"],
    ["plot", "explain"],
    ["export-demos"],
    ["study", "run"],
]


@pytest.mark.parametrize("args", HELPS, ids=lambda a: " ".join(a) or "serlfd")
def test_every_help_reads_at_80_columns(args):
    proc = run(*args, "--help")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert all(len(line) <= 80 for line in lines), max(lines, key=len)
    assert "…" not in proc.stdout  # nothing cut
    assert "<bool>" not in proc.stdout  # a flag takes no value
    # the help column is wide enough to read: no option's help squeezed under 40 columns
    starts = [
        m.start(2)
        for line in lines
        if (m := re.match(r"│ (?:[* ]  )?(--?[\w-]+(?:, -\w)?(?: <[^>]+>)?) +(\S)", line))
    ]
    assert starts and max(starts) <= 80 - 2 - 40, starts


def test_the_help_keeps_paragraphs_and_shows_the_plot_defaults_whole():
    proc = run("plot", "curves", "--help")
    text = proc.stdout
    assert "[default: no-minmax]" in text and "[default: log-to-mlflow]" in text
    assert re.search(r"--minmax +Band = min\.\.max over seeds", text)
    collect = run("collect", "--help").stdout
    assert "here and in the pybullet window." in collect  # the key table, whole


# --- 80 columns on a terminal: the progress bar -----------------------------------------------------


def test_train_at_80_columns_shows_elapsed_and_eta_uncut(tmp_path):
    s = PtySession(
        [*CLI, "train", "--domain", "push-simple", "--profile", "smoke", "--threads", "1"]
        + ["--results", str(tmp_path / "results")],
        tmp_path,
        env={"MLFLOW_TRACKING_URI": ""},
    )
    try:
        assert s.wait(timeout=300) == 0, s.tail()
    finally:
        s.kill()
    screen = s.display()
    text = "\n".join(screen)
    print("\n" + text.rstrip())
    (bar,) = [line for line in screen if line.startswith("ep ")]
    assert re.fullmatch(
        r"ep 2/2 ━+ score +-?\d+\.\d\d success +\d+% +\d+\.\d steps/s \d+:\d\d:\d\d ETA 0:00:00",
        bar,
    ), bar
    assert "…" not in text
    assert "pybullet build time" not in text and "INFO" not in text  # no banner, no MLflow INFO
    assert any(line.startswith("done: 2 episodes") for line in screen)


# --- files that mislead --------------------------------------------------------------------------


def test_check_demos_counts_in_words_and_takes_short_names(tmp_path):
    one = ROOT / "demos" / "robot-push-simple" / "ep_000.npz"
    proc = run("check-demos", one)
    assert proc.returncode == 0 and "1 episode of robot-push-simple" in proc.stdout
    proc = run("check-demos", "push-simple")
    assert proc.returncode == 0 and "episodes of robot-push-simple" in proc.stdout
    renamed = tmp_path / "ep_000.npz"
    renamed.write_text("a text file\n")
    line = error_line(run("check-demos", renamed))
    assert "not an .npz file" in line and "pickle" not in line


def test_runs_on_a_results_path_that_is_a_file(tmp_path):
    afile = tmp_path / "results.txt"
    afile.write_text("not a folder")
    line = error_line(run("runs", "--results", afile))
    assert str(afile) in line and "not a results folder" in line


# --- checkpoints: weights_only, a crafted pickle refused --------------------------------------------


class Crafted:
    """What a crafted checkpoint carries: unpickled, it runs a command."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_checkpoint_is_refused_and_runs_nothing(tmp_path):
    from serlfd_cli.grid.checkpoints import CHECKPOINT, load_checkpoint
    from serlfd_cli.grid.train import train
    from serlfd_cli.recipes import load_recipe
    from serlfd_cli.variants import get_variant

    recipe = load_recipe(
        recipe_path("robot-push-simple"),
        profile="smoke",
        overrides=["train.episodes=1", "tracking.rerun_every=0"],
    )
    run_dir = tmp_path / "run"
    train(recipe, get_variant("rlfd"), seed=3, run_dir=run_dir)
    state, _ = load_checkpoint(run_dir)  # what serlfd writes loads with weights_only=True
    assert state["episode"] == 1
    marker = tmp_path / "ran"
    torch.save({**state, "episode": Crafted(marker)}, run_dir / CHECKPOINT)
    line = error_line(run("train", "--resume", run_dir, "--no-track", cwd=tmp_path))
    assert f"{run_dir / CHECKPOINT}: refused:" in line and "posix.system" in line
    assert not marker.exists()  # nothing of the file ran
    # the loader itself refuses it too (and does not fall back to the previous one)
    with pytest.raises(Exception, match="refused"):
        load_checkpoint(run_dir)
    assert not marker.exists()


# --- 80 columns on a terminal: the collector ---------------------------------------------------


def _collector(tmp_path: Path, domain: str, columns: int = 80, lines: int = 24) -> PtySession:
    return PtySession(
        [*CLI, "collect", "--domain", domain, "--out", str(tmp_path / "demos")],
        tmp_path,
        columns=columns,
        lines=lines,
    )


def test_the_collector_keys_and_panel_read_whole_at_80_by_24(tmp_path):
    s = _collector(tmp_path, "push-simple")  # the short name, as `serlfd runs` prints it
    try:
        board = s.wait_screen(lambda lines: lines[0].startswith(" robot-push-simple"))
        print("\n" + "\n".join(board))
        assert all(len(line) <= 80 for line in board) and len(board) == 24
        assert board[-1].startswith("w/s a/d move") and board[-1].endswith("Q quit")
        assert any("last step's reward" in line and "score" in line for line in board)
        s.send("h")
        help_screen = s.wait_screen(lambda lines: any("Session keys" in x for x in lines))
        assert any(x.rstrip().endswith("here and in the pybullet window.") for x in help_screen)
        assert any("(any key: back to the board)" in x for x in help_screen)
        s.send("Q")
        assert s.wait() == 0
    finally:
        s.kill()


def test_below_80_by_24_the_collector_says_so(tmp_path):
    s = _collector(tmp_path, "pacman", columns=60, lines=20)
    try:
        small = s.wait_screen(lambda lines: "terminal too small" in lines[0])
        assert small[0] == "terminal too small: 60 x 20"
        assert any("at least 80 x 24" in line for line in small)
        assert any("Q quits" in line for line in small)
        assert all(len(line) <= 60 for line in small)
        s.resize(80, 24)  # made larger: the board comes back at once, no key pressed
        board = s.wait_screen(lambda lines: not lines[0].startswith("terminal too small"), 30)
        assert board[-1].startswith("w/s a/d move") or "Q quit" in board[-1], board
        s.send("Q")
        assert s.wait() == 0
    finally:
        s.kill()


def test_eval_scores_a_trained_run_logs_it_and_records_what_view_opens(
    serlfd, smoke_train, tmp_path
):
    from mlflow import MlflowClient

    args = [a for a in smoke_train if a != "--no-track"]
    out = serlfd(*args, "--domain", "robot-push-simple", "--results", tmp_path)
    assert out.returncode == 0, out.stderr
    (run_dir,) = (tmp_path / "runs").iterdir()
    out = serlfd("eval", run_dir, "--results", tmp_path, "--episodes", "2", "--record")
    assert out.returncode == 0, out.stderr
    assert "evaluated on seed 100777: 2 episodes, score " in out.stdout
    assert "success rate" in out.stdout
    run_id = json.loads((run_dir / "run.json").read_text())["run_id"]
    logged = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db").get_run(run_id).data.metrics
    assert logged["eval_episodes"] == 2.0 and "eval_score_mean" in logged
    (recording,) = run_dir.glob("eval.seed100777.*.rrd")
    assert recording.stat().st_size > 0
    out = serlfd("view", recording)
    assert out.returncode == 0 and str(recording) in out.stdout + out.stderr
    # the same on an 80 x 24 terminal: the progress bar and the score line read whole
    s = PtySession(
        [*CLI, "eval", str(run_dir), "--results", str(tmp_path), "--episodes", "2"], tmp_path
    )
    try:
        assert s.wait() == 0, s.tail()
    finally:
        s.kill()
    screen = s.display()
    print("\n" + "\n".join(screen))
    assert all(len(line) <= 80 for line in screen)
    text = " ".join(line.strip() for line in screen)  # words wrap whole at 80 columns
    assert "evaluated on seed 100777: 2 episodes, score " in text and "success rate" in text
