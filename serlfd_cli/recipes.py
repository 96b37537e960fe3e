"""Recipes: one YAML per (domain, agent) holding the paper's settings, validated on load.

A recipe file has the sections of :class:`Recipe` plus ``profiles``: named sets of dotted
overrides (``train.episodes: 3``) applied before validation. Command-line ``--set key=value``
overrides are applied after the profile. Every error names the file and the dotted field.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from serlfd_cli.agents import AGENTS, SACConfig, SQLConfig, TD3Config
from serlfd_cli.envs import DOMAINS
from serlfd_cli.errors import SerlfdError, check_choice, unknown_choice
from serlfd_cli.explain.senet import SENetConfig
from serlfd_cli.explain.shaping import ShapingConfig
from serlfd_cli.replay import ReplayConfig

PROFILES = ("smoke", "quick", "paper")
# The agents whose unused sections the digest hashes as null: the digests of the runs tracked
# before agents were registered. A later agent's section is hashed only when it is the one in use.
DIGEST_AGENT_SECTIONS = ("td3", "sac", "sql")
# Fields added after runs were tracked, with the value that leaves behaviour as it was: at that
# value the digest leaves them out, so those runs are still found (and skipped) by their digest.
DIGEST_NEUTRAL = {("sac", "log_q_min"): None, ("train", "precision"): "fp32"}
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


class TrackingConfig(BaseModel):
    """What the run writes besides its metrics."""

    precision: Literal["fp32", "bf16"] = Field(
        "fp32",
        description="fp32, or bf16: the convolutional networks and the SE-Net run in bfloat16 "
        "under autocast, everything else (weights, optimiser, buffers, losses) in fp32 "
        "(serlfd_cli.precision); refused on a CPU without bf16 units.",
    )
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
    """A fully resolved experiment: the domain, the agent and every hyperparameter."""

    model_config = ConfigDict(extra="forbid")

    domain: str = Field(description="Domain short name (a registered domain).")
    agent: str = Field(description="RLfD agent (a registered agent).")
    train: TrainConfig = Field(default_factory=TrainConfig)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    senet: SENetConfig = Field(default_factory=SENetConfig)
    shaping: ShapingConfig = Field(default_factory=ShapingConfig)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)
    td3: TD3Config | None = None
    sac: SACConfig | None = None
    sql: SQLConfig | None = None

    @field_validator("domain")
    @classmethod
    def _registered_domain(cls, name: str) -> str:
        if name not in DOMAINS:
            raise ValueError(unknown_choice("domain", name, DOMAINS))
        return name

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
        if getattr(self, self.agent) is None:
            setattr(self, self.agent, agent.load("config")())
        if agent.check_fits is not None:
            agent.load("check_fits")(self.agent_config, domain)
        return self

    @property
    def agent_config(self) -> BaseModel:
        return getattr(self, self.agent)

    def digest(self) -> str:
        """A short hash of every resolved setting: tracked runs are reused only when it matches."""
        data = self.model_dump(mode="json")
        for name in AGENTS:
            if name in data and data[name] is None and name not in DIGEST_AGENT_SECTIONS:
                del data[name]
        for (section, key), neutral in DIGEST_NEUTRAL.items():
            if isinstance(data.get(section), dict) and data[section].get(key, neutral) == neutral:
                data[section].pop(key, None)
        text = json.dumps(data, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def flat_params(self) -> dict[str, Any]:
        """Dotted key -> value for every setting that matters to this run (MLflow params)."""
        data = self.model_dump(mode="json", exclude={a for a in AGENTS if a != self.agent})
        return _flatten(data)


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


def recipe_path(domain: str, agent: str) -> Path:
    check_choice(domain, DOMAINS, "domain", field="domain")
    check_choice(agent, AGENTS, "agent", field="agent")
    path = RECIPES_DIR / f"{domain}_{agent}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in RECIPES_DIR.glob("*.yaml"))
        raise SerlfdError(
            f"no recipe for {domain} with {agent}; recipes: {', '.join(known)}", path=path
        )
    return path


def load_recipe(
    path: str | Path, profile: str = "paper", overrides: list[str] | tuple[str, ...] = ()
) -> Recipe:
    """Read, apply the profile and the overrides, validate. Raises SerlfdError naming file and field."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise SerlfdError("recipe file not found", path=path) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SerlfdError(f"not a readable YAML recipe ({first})", path=path) from None
    if not isinstance(data, dict):
        raise SerlfdError("a recipe must be a YAML mapping of sections", path=path)

    profiles = data.pop("profiles", {}) or {}
    if not isinstance(profiles, dict):
        raise SerlfdError("must map profile names to overrides", path=path, field="profiles")
    check_choice(profile, PROFILES, "profile", field="profile")
    profile_overrides = profiles.get(profile, {}) or {}
    if not isinstance(profile_overrides, dict):
        raise SerlfdError(
            "must be a mapping of dotted keys to values", path=path, field=f"profiles.{profile}"
        )
    for key, value in profile_overrides.items():
        _set_dotted(data, str(key), value, str(path))
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(data, key, value, "--set")

    try:
        return Recipe.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or None
        raise SerlfdError(err["msg"], path=path, field=field) from None
