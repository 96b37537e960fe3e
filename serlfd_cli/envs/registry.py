"""The domain registry: one :class:`DomainSpec` per task, the one place that describes it.

A domain module declares its spec and calls :func:`register_domain`, which also registers its env
with gymnasium; everything else (recipes, demonstration checks, collect, the estimate, the figures,
the CLI's help) looks the domain up here. A new domain is one module, one recipe and its demos::

    register_domain(DomainSpec(name="point-colour", env_id="me/PointColour-v0", entry_point=PointEnv,
                               predicate_names=("at_red", "at_green", "at_blue", "at_yellow"),
                               action_space=gym.spaces.Box(-1, 1, (2,), np.float32),
                               max_episode_steps=30, title="Point-Colour"))

The references that would import heavy modules (``entry_point``, ``keymap``, ``expert``,
``probe_states``, ``demo_filter``) may be given as ``"module:attribute"`` strings,
resolved on use.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from serlfd_cli.errors import SerlfdError, unknown_choice

Ref = Callable | Mapping | str | None  # an object, or "module:attribute" naming it


@dataclass(frozen=True)
class DomainSpec:
    """One domain of the paper (or a user's): its env and what the tool needs to know about it.

    Attributes:
        name: short name: ``--domain``, ``recipes/<name>_<agent>.yaml``, ``demos/<name>/``.
        env_id: the gymnasium id the env is registered under.
        entry_point: the env class (or ``"module:Class"``); ``kwargs`` go to its constructor.
        predicate_names: the predicate vocabulary p, in observation order.
        action_space: the env's action space; demonstrations are checked against it, and it
            decides which agents fit (``AgentSpec.action_space``).
        max_episode_steps: the env's own step limit (``train.max_episode_steps`` overrides it).
        title: the figures' panel title.
        short_title: the name in the narrow ``serlfd runs`` table (default: ``name``); every
            command takes it for ``name`` (``domain_spec``).
        state_shape: the raw state x of one step; None for a flat float32 vector of any length.
        state_dtype: the dtype of x.
        keymap: key -> action, what ``serlfd collect`` sends for each key press.
        expert: ``expert(env) -> key``, a scripted demonstrator (``scripts/record_demos.py``).
        demo_filter: ``demo_filter(collector) -> bool``, which scripted episodes become
            demonstrations (``scripts/record_demos.py``).
        colour_layouts: the reset layouts a demonstration may name (``meta.colour_layout``);
            empty: the domain has none and the field must be null.
        explanation_keys: per object, its true predicate and the distractors that explain the
            demonstrations equally well (``se_explanation_accuracy``, ``one_object``); None: none.
        probe_states: ``probe_states(name) -> (x, p)``, the fixed states the explanation accuracy
            is measured on (used where ``explanation_keys`` is set).
        paper_panels: agent -> the final scores the paper's Fig. 3 shows for it on this domain
            (rlfd, se, se-nu, se-nrs, gan-gcl; read off the paper's Fig. 3), or None for a panel without a
            table row. Its order is the figure's reading order within an agent.
        paper_demos: how many demonstrations the paper recorded (``scripts/record_demos.py``).
        score_digits: the decimals the results tables give this domain's scores (a robot score
            runs to tens; a Pacman episode scores 0 or 1, so its means need two).
    """

    name: str
    env_id: str
    entry_point: Ref
    predicate_names: tuple[str, ...]
    action_space: gym.spaces.Box | gym.spaces.Discrete
    max_episode_steps: int
    title: str
    short_title: str = ""
    state_shape: tuple[int, ...] | None = None
    state_dtype: str = "float32"
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    keymap: Ref = None
    expert: Ref = None
    demo_filter: Ref = None
    colour_layouts: tuple[str, ...] = ()
    explanation_keys: tuple[tuple[str, tuple[str, ...]], ...] | None = None
    probe_states: Ref = None
    paper_panels: Mapping[str, tuple[float, ...] | None] = field(default_factory=dict)
    paper_demos: int = 0
    score_digits: int = 1

    @property
    def discrete(self) -> bool:
        """Actions are integers (a ``Discrete`` space) rather than vectors."""
        return isinstance(self.action_space, gym.spaces.Discrete)

    @property
    def label(self) -> str:
        return self.short_title or self.name

    def load(self, attribute: str) -> Any:
        """The object behind a reference field (``"module:name"`` strings imported now)."""
        return resolve(getattr(self, attribute))


def resolve(ref: Ref) -> Any:
    """The object a reference names: a ``"module:attribute"`` string is imported, anything else is
    the object itself."""
    if not isinstance(ref, str):
        return ref
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


DOMAINS: dict[str, DomainSpec] = {}  # short name -> spec, in registration order


def register_domain(spec: DomainSpec) -> DomainSpec:
    """Add a domain (replacing one of the same name) and register its env with gymnasium."""
    DOMAINS[spec.name] = spec
    if spec.env_id in gym.registry:
        del gym.registry[spec.env_id]
    # The envs end their own episodes, so no TimeLimit wrapper.
    gym.register(id=spec.env_id, entry_point=spec.entry_point, kwargs=dict(spec.kwargs))
    return spec


def unregister_domain(name: str) -> None:
    spec = DOMAINS.pop(name)
    gym.registry.pop(spec.env_id, None)


def domain_spec(name: str, field: str | None = "domain") -> DomainSpec:
    """A domain's spec from any of its names: its name (``robot-push-simple``), the short one of
    the narrow ``serlfd runs`` table (``push-simple``) or its env id; every command takes all
    three. Unknown -> SerlfdError naming ``field``, with the one wording every command uses."""
    if name in DOMAINS:
        return DOMAINS[name]
    for spec in DOMAINS.values():
        if name in (spec.env_id, spec.short_title):
            return spec
    raise SerlfdError(unknown_choice("domain", name, DOMAINS), field=field)


def domain_names() -> tuple[str, ...]:
    return tuple(DOMAINS)


def domain_help() -> str:
    """``"a, b, c or d"``: the registered domains, for help texts."""
    return one_of(list(DOMAINS))


def domain_names_help() -> str:
    """The registered domains for a ``--domain`` help, with the short names ``serlfd runs``
    shows (every command takes them too)."""
    short = [spec.short_title for spec in DOMAINS.values() if spec.short_title]
    aka = f" (or the short name `serlfd runs` shows: {one_of(short)})" if short else ""
    return domain_help() + aka


def one_of(items: list[str]) -> str:
    """``["a", "b", "c"]`` -> ``"a, b or c"``."""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"
