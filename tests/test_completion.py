"""Shell completion through typer: --show-completion, --install-completion, and the values."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from serlfd_cli import completion
from serlfd_cli.envs import DOMAINS
from serlfd_cli.variants import VARIANTS

SERLFD = Path(sys.executable).parent / "serlfd"


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """A clean environment with HOME in tmp (installing completion writes there)."""
    keep = {k: v for k, v in os.environ.items() if k in ("PATH", "LANG", "LC_ALL", "SYSTEMROOT")}
    return {**keep, "HOME": str(tmp_path), **extra}


def _complete(tmp_path: Path, words: str, cword: int) -> list[str]:
    """What bash's completion function receives for ``words`` (the word at ``cword``)."""
    proc = subprocess.run(
        [str(SERLFD)],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(
            tmp_path, _SERLFD_COMPLETE="complete_bash", COMP_WORDS=words, COMP_CWORD=str(cword)
        ),
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def test_help_offers_completion(tmp_path):
    proc = subprocess.run(
        [str(SERLFD), "--help"], capture_output=True, text=True, timeout=120, env=_env(tmp_path)
    )
    assert proc.returncode == 0
    assert "--install-completion" in proc.stdout and "--show-completion" in proc.stdout


@pytest.mark.parametrize("shell", ["bash", "zsh", "fish"])
def test_show_completion_prints_the_script(tmp_path, shell):
    proc = subprocess.run(
        [str(SERLFD), "--show-completion", shell],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(tmp_path),
    )
    assert proc.returncode == 0, proc.stderr
    assert "_SERLFD_COMPLETE" in proc.stdout and "serlfd" in proc.stdout


def test_install_completion_writes_into_home(tmp_path):
    proc = subprocess.run(
        [str(SERLFD), "--install-completion", "bash"],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(tmp_path, SHELL="/bin/bash"),
    )
    assert proc.returncode == 0, proc.stderr
    script = tmp_path / ".bash_completions" / "serlfd.sh"
    assert "_SERLFD_COMPLETE=complete_bash" in script.read_text()
    assert f"source '{script}'" in (tmp_path / ".bashrc").read_text()


def test_commands_and_option_values_complete(tmp_path):
    assert _complete(tmp_path, "serlfd ex", 1) == ["export-demos"]
    assert _complete(tmp_path, "serlfd train --domain robot-p", 3) == [
        "robot-push-simple",
        "robot-push",
    ]
    assert _complete(tmp_path, "serlfd train --agent s", 3) == ["sac", "sql"]
    assert _complete(tmp_path, "serlfd train --profile q", 3) == ["quick"]
    assert _complete(tmp_path, "serlfd ablate --variants rlfd,se", 3) == [
        "rlfd,se",
        "rlfd,se-nu",
        "rlfd,se-nrs",
        "rlfd,se-rfree",
        "rlfd,se-nu-rfree",
        "rlfd,se-nrs-rfree",
    ]
    assert "--domain" in _complete(tmp_path, "serlfd ablate --do", 2)


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
def test_the_bash_script_completes_in_bash(tmp_path):
    """The script as a user sources it, run by bash itself."""
    script = subprocess.run(
        [str(SERLFD), "--show-completion", "bash"],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(tmp_path),
    ).stdout
    (tmp_path / "serlfd.sh").write_text(script)
    bin_dir = str(SERLFD.parent)
    proc = subprocess.run(
        [
            "bash",
            "--norc",
            "-c",
            f"export PATH={bin_dir}:$PATH; source {tmp_path / 'serlfd.sh'}; "
            "COMP_WORDS=(serlfd train --domain pa); COMP_CWORD=3; "
            "_serlfd_completion serlfd; printf '%s\\n' \"${COMPREPLY[@]}\"",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(tmp_path),
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["pacman"]


def test_completion_lists_match_the_project():
    from serlfd_cli.recipes import AGENTS, PROFILES

    assert [a for a, _ in completion.complete_agent("")] == list(AGENTS)
    assert completion.complete_agent("sq") == [("sql", "SQLfD (pacman)")]
    assert tuple(completion.PROFILES) == tuple(PROFILES)
    assert [d for d, _ in completion.complete_domain("")] == list(DOMAINS)
    assert [v for v, _ in completion.complete_variant("")] == list(VARIANTS)
    assert [v for v, _ in completion.complete_variants("")] == ["all", *VARIANTS]
    assert [v for v, _ in completion.complete_variants("se,rlfd,g")] == [
        "se,rlfd,gan-gcl",
        "se,rlfd,gan-gcl-potential",
    ]
    assert completion.complete_variants("se,") == [
        (f"se,{v}", VARIANTS[v].label_for("td3")) for v in VARIANTS if v != "se"
    ]
