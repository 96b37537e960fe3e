"""Whether a study's plan predates its runs, computed from git, never from a fixed sentence.

The plan that matters is the rule as the study file holds it now: the commit that gave the file
its current ``rule`` (and comparisons) is found in the file's history. A run predates that plan
unless the commit it was trained at (its ledger entry's ``commit``) descends from it; an entry
trained at a commit git does not know, or imported from an older histories file, cannot be shown
to follow the plan. The page says, arm by arm, which is which.
"""

from __future__ import annotations

import subprocess
from functools import cache
from pathlib import Path

import yaml

from serlfd_cli.studies.schema import STUDIES_DIR

ROOT = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@cache
def _is_ancestor(older: str, newer: str) -> bool:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "merge-base", "--is-ancestor", older, newer],
            capture_output=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0


def _plan_of(text: str) -> tuple | None:
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError:
        return None
    return repr((data.get("rule"), data.get("comparisons")))


def plan_commit(name: str) -> tuple[str, str] | None:
    """(commit, date) of the oldest commit from which the study file's rule and comparisons are
    what they are now; None when the file is not committed (or git is not at hand)."""
    path = (STUDIES_DIR / f"{name}.yaml").resolve()
    try:
        rel = path.relative_to(ROOT).as_posix()
    except ValueError:
        return None
    log = _git("log", "--format=%H %cs", "--", rel)
    if not log:
        return None
    current = _plan_of(path.read_text(encoding="utf-8"))
    since = None
    for line in log.splitlines():  # newest first
        commit, date = line.split()
        if _plan_of(_git("show", f"{commit}:{rel}") or "") != current:
            break
        since = (commit, date)
    return since


def preregistration(name: str, entries) -> str:
    """The study page's line: did the plan as it stands come before every arm's runs?"""
    plan = plan_commit(name)
    if plan is None:
        return "**Pre-registration** (from git): the study file's plan is not committed yet."
    commit, date = plan
    head = f"**Pre-registration** (from git): the rule and comparisons as they stand were committed in `{commit[:7]}` ({date})"
    if not entries:
        return head + "; no run yet."
    after, before, unknown = {}, {}, {}
    for entry in entries.values():
        trained = (entry.commit or "unknown").removesuffix("+dirty")
        arm = entry.arm
        if (
            trained == "unknown"
            or entry.source.startswith("imported")
            or _git("cat-file", "-e", f"{trained}^{{commit}}") is None
        ):
            unknown[arm] = unknown.get(arm, 0) + 1
        elif _is_ancestor(commit, trained):
            after[arm] = after.get(arm, 0) + 1
        else:
            before[arm] = before.get(arm, 0) + 1
    if not before and not unknown:
        return (
            head + ": every run was trained at a commit that holds it, so the plan predates them."
        )
    parts = []
    if before:
        parts.append(
            "trained before it: "
            + ", ".join(
                f"`{a}` ({n} run{'s' if n != 1 else ''})" for a, n in sorted(before.items())
            )
        )
    if unknown:
        parts.append(
            "of a commit git cannot place (imported, or trained on code that never landed): "
            + ", ".join(f"`{a}` ({n})" for a, n in sorted(unknown.items()))
        )
    tail = "; ".join(parts)
    n = sum(after.values())
    rest = f"; the other {n} run{'s were' if n != 1 else ' was'} trained after it" if n else ""
    return f"{head}. Not pre-registered for these runs, {tail}{rest}."
