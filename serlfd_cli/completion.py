"""Shell completion of option values (domains, agents, variants, profiles, formats).

Typer gives every command ``--install-completion`` and ``--show-completion`` (bash, zsh, fish,
PowerShell); these functions complete the values of the options that take a name. They run on
every TAB press, so they import nothing heavy (no torch, no MLflow): the domains and agents come
from their registries (which import neither), the profile names are listed here and a test checks
them against ``serlfd_cli.recipes``.
"""

from __future__ import annotations

from serlfd_cli.agents import AGENTS
from serlfd_cli.envs import DOMAINS
from serlfd_cli.variants import VARIANTS

PROFILES = {
    "smoke": "seconds, for tests",
    "quick": "a 2-core CPU budget",
    "paper": "the paper's settings",
}


def _starting(choices: dict[str, str], incomplete: str) -> list[tuple[str, str]]:
    return [(name, help_) for name, help_ in choices.items() if name.startswith(incomplete)]


def complete_domain(incomplete: str) -> list[tuple[str, str]]:
    return _starting({name: spec.env_id for name, spec in DOMAINS.items()}, incomplete)


def complete_agent(incomplete: str) -> list[tuple[str, str]]:
    """Each agent with its title and the labels of the domains it fits (``TD3fD (push, ...)``)."""
    described = {
        name: f"{spec.title} ({', '.join(DOMAINS[d].label for d in spec.domains)})"
        for name, spec in AGENTS.items()
    }
    return _starting(described, incomplete)


def complete_variant(incomplete: str) -> list[tuple[str, str]]:
    return _starting({name: v.label_for("td3") for name, v in VARIANTS.items()}, incomplete)


def complete_variants(incomplete: str) -> list[tuple[str, str]]:
    """``--variants a,b,...``: ``all``, or the next name of a comma-separated list."""
    head, _, last = incomplete.rpartition(",")
    taken = set(head.split(",")) if head else set()
    prefix = f"{head}," if head else ""
    found = [
        (prefix + name, v.label_for("td3"))
        for name, v in VARIANTS.items()
        if name.startswith(last) and name not in taken
    ]
    if not head and "all".startswith(last):
        found.insert(0, ("all", "every variant"))
    return found


def complete_profile(incomplete: str) -> list[tuple[str, str]]:
    return _starting(PROFILES, incomplete)
