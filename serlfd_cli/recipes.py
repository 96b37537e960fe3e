"""Recipes: one YAML per (domain, agent) holding the paper's settings, validated on load.

A recipe file has the sections of :class:`Recipe` plus ``profiles``: named sets of dotted
overrides (``train.episodes: 3``). Command-line ``--set key=value`` overrides are applied after the
profile. Validation runs in that order, so that no override hides a bad field: the file on its own,
then the file with each of its profiles, then with the chosen profile and the ``--set`` values.
An error names where the bad value was written (the file and its dotted field, the profile, or the
``--set`` flag and its value) and every field that is wrong there, not only the first.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails

from serlfd_cli.agents import AGENTS
from serlfd_cli.agents.registry import default_agent
from serlfd_cli.algorithm.replay import ReplayConfig
from serlfd_cli.envs import DOMAINS, domain_spec
from serlfd_cli.errors import SerlfdError, check_choice, unknown_choice
from serlfd_cli.explain.senet import SENetConfig
from serlfd_cli.explain.shaping import ShapingConfig

PROFILES = ("smoke", "quick", "paper")
# Fields added after runs were tracked, with the value that leaves behaviour as it was: at that
# value the digest leaves them out, so those runs are still found (and skipped) by their digest
# (an agent's own such fields are in its registry entry, AgentSpec.digest_neutral).
DIGEST_NEUTRAL = {
    ("train", "precision"): "fp32",
    ("train", "env_options"): [],
}
RECIPES_DIR = Path(
    os.environ.get("SERLFD_RECIPES", Path(__file__).resolve().parents[1] / "recipes")
)


class TrainConfig(BaseModel):
    """The outer loop of Algorithm 1."""

    model_config = ConfigDict(extra="forbid")

    episodes: int = Field(
        3000,
        ge=1,
        description="Training episodes after pretraining and the random rollouts (x axis of the curves).",
    )
    batch_size: int = Field(64, ge=1, description="Agent minibatch size.")
    updates_per_step: int = Field(2, ge=0, description="Agent gradient steps per environment step.")
    pretrain_steps: int = Field(
        200,
        ge=0,
        description="Agent updates on the demonstrations alone before any rollout (shaping off).",
    )
    initial_random_steps: int = Field(
        5000,
        ge=0,
        description="Environment steps of uniformly random actions rolled out before training (the K random episodes of Algorithm 1).",
    )
    updates_during_random: bool = Field(
        False,
        description="Also update the agent (updates_per_step per env step) during the initial "
        "random rollouts; Algorithm 1 only rolls them out.",
    )
    step_cost: float = Field(
        0.0,
        description="A constant added to the agent's reward every step (a control for the "
        "shaping's mean; the score never includes it). 0: none, as in the paper.",
    )
    score_window: int = Field(
        100, ge=1, description="Episodes averaged for the reported score (the curves' y value)."
    )
    max_episode_steps: int | None = Field(
        None, ge=1, description="Override the domain's step limit (50 robot, 2000 Pacman)."
    )
    precision: Literal["fp32", "bf16"] = Field(
        "fp32",
        description="fp32, or bf16: the convolutional networks and the SE-Net run in bfloat16 "
        "under autocast, everything else (weights, optimiser, buffers, losses) in fp32 "
        "(serlfd_cli.algorithm.precision); refused on a CPU without bf16 units.",
    )
    env_options: tuple[str, ...] = Field(
        (),
        description="The authors' settings of the push tasks to train on, by factor: control, "
        "table_height, start, reward, table_edge, objects (serlfd_cli.envs.fidelity; "
        "results/env-fidelity/). The demonstrations are replayed in that env and take its "
        "rewards; one that no longer replays is refused. Empty: our tasks as they are.",
    )

    @field_validator("env_options")
    @classmethod
    def _known_factors(cls, factors: tuple[str, ...]) -> tuple[str, ...]:
        from serlfd_cli.envs.fidelity import FACTORS

        for factor in factors:
            if factor not in FACTORS:
                raise ValueError(unknown_choice("env option", factor, FACTORS))
        if len(set(factors)) != len(factors):
            raise ValueError("an env option is named twice")
        return factors


class TrackingConfig(BaseModel):
    """What the run writes besides its metrics."""

    model_config = ConfigDict(extra="forbid")

    rerun_every: int = Field(
        100,
        ge=0,
        description="Record every K-th episode to Rerun and as an explanation artifact (0 = never).",
    )
    checkpoint_every: int = Field(
        100,
        ge=0,
        description="Checkpoint every N episodes for resume (0 = only at the start and the end).",
    )
    log_every: int = Field(
        10, ge=1, description="Flush metrics to the tracking store every N episodes."
    )


class Recipe(BaseModel):
    """A fully resolved experiment: the domain, the agent and every hyperparameter.

    Besides the sections below, a recipe holds its agent's section, named after the agent
    (the recipe's ``agent:``) and validated by the config model of the agent's registry entry
    (``serlfd_cli.agents``); it is filled with that model's defaults when the file leaves it out.
    Another registered agent's section may be given too (it is validated and unused). Any other
    top-level name is refused.
    """

    model_config = ConfigDict(extra="allow")

    domain: str = Field(
        description="Domain: a registered domain's name (its short name or env id are read as it)."
    )
    agent: str = Field(description="RLfD agent (a registered agent).")
    train: TrainConfig = Field(default_factory=TrainConfig)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    senet: SENetConfig = Field(default_factory=SENetConfig)
    shaping: ShapingConfig = Field(default_factory=ShapingConfig)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)

    @model_validator(mode="wrap")
    @classmethod
    def _agent_sections(cls, data: Any, handler) -> Recipe:
        """Validate each agent section with its agent's config model (its errors keep their
        dotted place, ``<agent>.tau``) and refuse every other name outside the fields."""
        problems: list[InitErrorDetails] = []
        if isinstance(data, dict):
            data = dict(data)
            for name in [key for key in data if key not in cls.model_fields]:
                if name not in AGENTS:
                    problems.append(_problem("extra_forbidden", (name,), data.pop(name)))
                elif data[name] is not None and not isinstance(data[name], BaseModel):
                    section = _without_replay_gamma(data[name], data.get("replay"))
                    try:
                        data[name] = AGENTS[name].load("config").model_validate(section)
                    except ValidationError as exc:
                        problems += [
                            _problem(e["type"], (name, *e["loc"]), e["input"], e)
                            for e in exc.errors()
                        ]
                        data.pop(name)
        try:
            recipe = handler(data)
        except ValidationError as exc:
            if not problems:
                raise
            problems += [_problem(e["type"], e["loc"], e["input"], e) for e in exc.errors()]
        if problems:
            raise ValidationError.from_exception_data(cls.__name__, problems)
        return recipe

    @field_validator("domain")
    @classmethod
    def _registered_domain(cls, name: str) -> str:
        try:
            return domain_spec(name).name  # one name per domain, whichever of its names was given
        except SerlfdError:
            raise ValueError(unknown_choice("domain", name, DOMAINS)) from None

    @field_validator("agent")
    @classmethod
    def _registered_agent(cls, name: str) -> str:
        if name not in AGENTS:
            raise ValueError(unknown_choice("agent", name, AGENTS))
        return name

    @model_validator(mode="after")
    def _agent_section(self) -> Recipe:
        domain, agent = DOMAINS[self.domain], AGENTS[self.agent]
        if not agent.fits(domain):
            fitting = [a.name for a in AGENTS.values() if a.fits(domain)]
            raise ValueError(
                f"agent {self.agent!r} does not fit domain {self.domain!r} "
                f"({domain.name} takes {' or '.join(fitting) or 'no registered agent'})"
            )
        if self.train.env_options:
            from serlfd_cli.envs.fidelity import PUSH_TASKS

            if self.domain.removeprefix("robot-") not in PUSH_TASKS:
                raise ValueError(
                    f"train.env_options: the authors' settings exist for robot-push-simple and "
                    f"robot-push, not {self.domain!r}"
                )
        if getattr(self, self.agent, None) is None:
            setattr(self, self.agent, agent.load("config")())
        if agent.check_fits is not None:
            agent.load("check_fits")(self.agent_config, domain)
        return self

    @property
    def agent_config(self) -> BaseModel:
        """The agent's section: its registry entry's config model."""
        return getattr(self, self.agent)

    def digest(self) -> str:
        """A short hash of every resolved setting: tracked runs are reused only when it matches.

        It hashes the layout the first runs were tracked under, so that their digests stay
        valid: the agents registered with ``digest_legacy`` (the paper's three) appear as null
        when unused and hold the discount in their section, and each field at its neutral value
        (``DIGEST_NEUTRAL``, ``AgentSpec.digest_neutral``) is left out."""
        data = self.model_dump(mode="json")
        neutral = dict(DIGEST_NEUTRAL)
        for name, spec in AGENTS.items():
            if spec.digest_legacy:
                data.setdefault(name, None)
            neutral.update({(name, key): value for key, value in spec.digest_neutral.items()})
        if AGENTS[self.agent].digest_legacy:
            data[self.agent]["gamma"] = data["replay"]["gamma"]
        for (section, key), value in neutral.items():
            if isinstance(data.get(section), dict) and data[section].get(key, value) == value:
                data[section].pop(key, None)
        text = json.dumps(data, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def flat_params(self) -> dict[str, Any]:
        """Dotted key -> value for every setting that matters to this run (MLflow params)."""
        data = self.model_dump(mode="json", exclude={a for a in AGENTS if a != self.agent})
        return _flatten(data)


def _without_replay_gamma(section: Any, replay: Any) -> Any:
    """An agent section written before the discount was declared once (a run folder's
    run.json, an old recipe) named it there too: it is dropped where it equals replay.gamma, and
    refused, naming replay.gamma, where it does not."""
    if not isinstance(section, dict) or "gamma" not in section:
        return section
    given = replay.get("gamma") if isinstance(replay, dict) else None
    declared = ReplayConfig.model_fields["gamma"].default if given is None else given
    if section["gamma"] != declared:
        return section
    return {key: value for key, value in section.items() if key != "gamma"}


def _problem(kind: str, loc: tuple, value: Any, error: dict | None = None) -> InitErrorDetails:
    """One line of a ValidationError, for errors found outside pydantic's own pass."""
    from pydantic_core import PydanticCustomError

    if error is None or kind in ("extra_forbidden", "missing"):
        return InitErrorDetails(type=kind, loc=loc, input=value)
    return InitErrorDetails(type=PydanticCustomError(kind, error["msg"]), loc=loc, input=value)


def _flatten(data: dict, prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _set_dotted(data: dict, dotted: str, value: Any, source: str) -> None:
    node = data
    *parents, leaf = dotted.split(".")
    for part in parents:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise SerlfdError(
                f"cannot set {dotted!r}: {part!r} is not a section", path=source, field=dotted
            )
        node = child
    node[leaf] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``"train.episodes=10"`` -> ``("train.episodes", 10)``; the value is parsed as YAML."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise SerlfdError(f"override {text!r} is not key=value", field="--set")
    try:
        return key.strip(), yaml.safe_load(raw)
    except yaml.YAMLError:
        return key.strip(), raw


def recipe_path(domain: str, agent: str | None = None) -> Path:
    """``recipes/<domain>_<agent>.yaml`` for any name of the domain; ``agent`` None: the
    domain's own (``serlfd_cli.agents.registry.default_agent``)."""
    domain = domain_spec(domain, "--domain").name
    agent = default_agent(domain) if agent is None else agent
    check_choice(agent, AGENTS, "agent", field="--agent")
    path = RECIPES_DIR / f"{domain}_{agent}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in RECIPES_DIR.glob("*.yaml"))
        ours = [k.split("_", 1)[1] for k in known if k.split("_", 1)[0] == domain]
        hint = (
            f"{domain} has recipes for {', '.join(ours)}"
            if ours
            else f"recipes: {', '.join(known)}"
        )
        raise SerlfdError(
            f"no recipe for {domain} with {agent}; {hint} (give --agent, or --recipe FILE)",
            path=path,
        )
    return path


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise SerlfdError("recipe file not found", path=path) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SerlfdError(f"not a readable YAML recipe ({first})", path=path) from None
    if not isinstance(data, dict):
        raise SerlfdError("a recipe must be a YAML mapping of sections", path=path)
    return data


def _problems(exc: ValidationError) -> list[tuple[str, str]]:
    """(dotted field, message) of every error pydantic found, in its order."""
    found = []
    for err in exc.errors():
        field = ".".join(str(p) for p in err["loc"])
        message = "no such field" if err["type"] == "extra_forbidden" else err["msg"]
        if err["type"] == "extra_forbidden" and err["loc"][1:] == ("gamma",):
            message += " (the discount is replay.gamma, declared once for every agent)"
        found.append((field, message))
    return found


def _joined(problems: list[tuple[str, str]]) -> str:
    """The message of a SerlfdError whose field is the first problem's: that problem's message,
    then every other problem as ``; field 'x': message``."""
    (_, first), *rest = problems
    return "; ".join([first, *(f"field '{f}': {m}" if f else m for f, m in rest)])


def _covers(key: str, field: str) -> bool:
    """A dotted override ``key`` set ``field`` (or a section around it, or a field inside it)."""
    return field == key or field.startswith(key + ".") or key.startswith(field + ".")


def _validate(data: dict) -> tuple[Recipe | None, list[tuple[str, str]]]:
    try:
        return Recipe.model_validate(data), []
    except ValidationError as exc:
        return None, _problems(exc)


def load_recipe(
    path: str | Path, profile: str = "paper", overrides: list[str] | tuple[str, ...] = ()
) -> Recipe:
    """Read, validate, apply the profile and the overrides, validate again.

    The file is validated on its own first, then with each of its profiles, then with the
    chosen profile and ``overrides`` (``--set`` values): a bad field is reported where it was
    written, even where a profile or an override would replace it. Raises SerlfdError naming the
    file and field(s), the profile, or ``--set`` and the values given there."""
    path = Path(path)
    data = _read_yaml(path)
    profiles = data.pop("profiles", {}) or {}
    if not isinstance(profiles, dict):
        raise SerlfdError("must map profile names to overrides", path=path, field="profiles")
    check_choice(profile, PROFILES, "profile", field="--profile")

    # 1. the file as written (what --profile smoke or a --set would otherwise hide)
    _, problems = _validate(data)
    if problems:
        raise SerlfdError(_joined(problems), path=path, field=problems[0][0] or None)
    # 2. the file with each of its profiles (one the user did not ask for is checked too)
    chosen, recipe = None, None
    for name in (profile, *sorted(set(profiles) - {profile})):
        entries = profiles.get(name, {}) or {}
        where = f"profiles.{name}"
        if not isinstance(entries, dict):
            raise SerlfdError("must be a mapping of dotted keys to values", path=path, field=where)
        merged = copy.deepcopy(data)
        for key, value in entries.items():
            _set_dotted(merged, str(key), value, str(path))
        validated, problems = _validate(merged)
        if problems:
            named = [(f"{where}.{f}" if f else where, m) for f, m in problems]
            raise SerlfdError(_joined(named), path=path, field=named[0][0])
        if name == profile:
            chosen, recipe = merged, validated
    if not overrides:
        return recipe
    # 3. the chosen profile with the command line's overrides
    given = []
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(chosen, key, value, "--set")
        given.append((key, text))
    recipe, problems = _validate(chosen)
    if problems:
        from_set = []
        for field, message in problems:
            texts = [text for key, text in given if field and _covers(key, field)]
            if texts:
                from_set.append(f"{texts[-1]}: {message}")
        if from_set:
            raise SerlfdError("; ".join(from_set), field="--set")
        raise SerlfdError(_joined(problems), path=path, field=problems[0][0] or None)
    return recipe
