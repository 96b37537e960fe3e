"""A study file: one question of the paper, its runs and the rule that answers it, as data.

A study is a YAML file in ``studies/`` (``serlfd study list``). It names the panels (domain and
agent), the arms (a label, a variant, recipe overrides, a line of description), the seeds and the
comparisons, and fixes the decision rule before any run: the statistic, the test, the level, the
minimum number of seeds and the smallest gain that counts. Every field is checked on load, and an
error names the file and the dotted field, as a recipe's does.

A *cell* is one run of the study: (panel, arm, seed). Its recipe is the panel's recipe with the
study's profile, ``train.episodes`` and the arm's overrides, as the arm's variant runs it
(``serlfd_cli.variants.for_variant``); the recipe's digest is the cell's identity in the ledger.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from serlfd_cli.errors import SerlfdError

STUDIES_DIR = Path(
    os.environ.get("SERLFD_STUDIES", Path(__file__).resolve().parents[2] / "studies")
)


def parse_panel(text: str) -> tuple[str, str]:
    """``"robot-push/td3"`` -> ``("robot-push", "td3")``, both registered."""
    from serlfd_cli.agents import AGENTS
    from serlfd_cli.envs import DOMAINS
    from serlfd_cli.errors import unknown_choice

    domain, sep, agent = text.partition("/")
    if not sep:
        raise ValueError(f"a panel is <domain>/<agent>, got {text!r}")
    if domain not in DOMAINS:
        raise ValueError(unknown_choice("domain", domain, DOMAINS))
    if agent not in AGENTS:
        raise ValueError(unknown_choice("agent", agent, AGENTS))
    return domain, agent


class Rule(BaseModel):
    """How a comparison ends, fixed before the first run.

    With ``d`` the difference of the arms' mean final scores and ``[lo, hi]`` its two-sided
    ``1 - level`` interval from the test: **holds** when both arms have at least ``min_seeds``
    seeds and ``lo > 0``; **fails** when they do and ``hi < min_effect`` (the data rule out a gain
    that matters); **undecided** otherwise."""

    model_config = ConfigDict(extra="forbid")

    statistic: Literal["final_score", "final_success"] = Field(
        "final_score",
        description="Per seed, at the last episode every seed of the arm reached: final_score, "
        "the mean score of the last 100 training episodes (the paper's curves' y value); "
        "final_success, their success rate (0 to 1), for arms whose rewards differ in scale.",
    )
    test: Literal["welch", "permutation"] = Field(
        "welch",
        description="welch: Welch's t interval and p; permutation: the exact permutation p of the "
        "difference of means (scipy), with Welch's interval for the bounds.",
    )
    level: float = Field(0.05, gt=0, lt=1, description="Two-sided level of the test.")
    min_seeds: int = Field(3, ge=2, description="Fewer seeds in either arm: undecided.")
    min_effect: float = Field(
        10.0,
        ge=0,
        description="The smallest gain that counts as a gain, in the statistic's "
        "units (score points, or a success rate).",
    )


class Arm(BaseModel):
    """One group of runs: a variant with recipe overrides, under its own label."""

    model_config = ConfigDict(extra="forbid")

    label: str = Field(description="Unique within the study; lower case, digits and '-'.")
    variant: str = Field(description="A registered variant (serlfd_cli.variants).")
    set: list[str] = Field(default_factory=list, description="Recipe overrides, key=value.")
    about: str = Field(description="One line: what this arm is.")
    panels: list[str] | None = Field(None, description="Only these of the study's panels.")
    seeds: list[int] | dict[str, list[int]] | None = Field(
        None, description="Seeds instead of the study's, for every panel or per panel."
    )

    @field_validator("label")
    @classmethod
    def _slug(cls, label: str) -> str:
        from serlfd_cli.variants import check_label

        if not label:
            raise ValueError("an arm needs a label")
        try:
            check_label(label)  # the rule of every run's label
        except SerlfdError as exc:
            raise ValueError(exc.message) from None
        return label

    @field_validator("variant")
    @classmethod
    def _registered(cls, name: str) -> str:
        from serlfd_cli.errors import unknown_choice
        from serlfd_cli.variants import VARIANTS

        if name not in VARIANTS:
            raise ValueError(unknown_choice("variant", name, VARIANTS))
        return name

    @field_validator("set")
    @classmethod
    def _key_values(cls, items: list[str]) -> list[str]:
        for item in items:
            key, sep, _ = item.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"an override is key=value, got {item!r}")
        return items


class Comparison(BaseModel):
    """Arm ``a`` against arm ``b`` on every panel both run (or ``panels``)."""

    model_config = ConfigDict(extra="forbid")

    a: str
    b: str
    claim: int | str | None = Field(
        -1,
        description="The paper's claim it tests (1-5), or a tag of a claim of ours (precision); "
        "null for a control; default: the study's.",
    )
    panels: list[str] | None = None
    seeds: list[int] | None = Field(None, description="Only these seeds of both arms.")
    margin: float | None = Field(
        None,
        ge=0,
        description="A non-inferiority comparison: a holds when the interval of a - b lies above "
        "-margin, fails when it lies below -margin; the score's margin in points.",
    )
    metrics: dict[str, float] = Field(
        default_factory=dict,
        description="Non-inferiority of diagnostics too: metric -> margin, each metric's mean "
        "over a run's last 100 episodes compared as the score is.",
    )


class Screen(BaseModel):
    """A search's pick rule: the best mean of ``metrics`` over the last ``window`` episodes; among
    arms within ``tie`` of the best, the one with the higher final score."""

    model_config = ConfigDict(extra="forbid")

    metrics: list[str]
    window: int = Field(50, ge=1)
    tie: float = Field(0.02, ge=0)


class Study(BaseModel):
    """A study file (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")

    name: str
    claim: int | None = Field(None, ge=1, le=5, description="The paper's claim (1-5), or null.")
    question: str
    written: str = Field(description="When the plan was written, and what was known then.")
    profile: Literal["smoke", "quick", "paper"] = "quick"
    episodes: int | None = Field(None, ge=1, description="train.episodes of every run.")
    seeds: list[int]
    unseen_seeds: list[int] = Field(
        default_factory=list,
        description="Seeds no earlier run of the question saw; reported alone.",
    )
    panels: list[str]
    paper: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="panel -> arm label -> the paper's final score (Fig. 3)."
    )
    reuse: list[str] = Field(
        default_factory=list,
        description="Studies whose ledgers' runs (same panel, label, seed and digest) count here.",
    )
    supersedes: list[str] = Field(
        default_factory=list,
        description="Studies whose rows of the same comparisons (claim, panel, arms, statistic) "
        "this one settles instead, with more seeds or a longer budget; a study that reuses "
        "another's runs supersedes it too. Their rows move below the claims table.",
    )
    eval_episodes: int | None = Field(
        None,
        ge=1,
        le=1000,
        description="Episodes of `serlfd eval` (the greedy policy on fresh seeds) each run gets "
        "as it lands in the ledger; the report shows their score beside the training score.",
    )
    arms: list[Arm]
    comparisons: list[Comparison] = Field(default_factory=list)
    rule: Rule = Field(default_factory=Rule)
    screen: Screen | None = None

    @field_validator("panels")
    @classmethod
    def _panels(cls, panels: list[str]) -> list[str]:
        for panel in panels:
            parse_panel(panel)
        if len(set(panels)) != len(panels) or not panels:
            raise ValueError("give at least one panel, each once")
        return panels

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, seeds: list[int]) -> list[int]:
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError("give distinct seeds")
        return seeds

    @model_validator(mode="after")
    def _consistent(self) -> Study:
        labels = [arm.label for arm in self.arms]
        twice = sorted({x for x in labels if labels.count(x) > 1})
        if twice:
            raise ValueError(f"arm labels must be unique; twice: {', '.join(twice)}")
        for arm in self.arms:
            for panel in self.arm_panels(arm):
                if panel not in self.panels:
                    raise ValueError(f"arm {arm.label!r}: panel {panel!r} is not a study panel")
            if isinstance(arm.seeds, dict):
                for panel in arm.seeds:
                    if panel not in self.arm_panels(arm):
                        raise ValueError(f"arm {arm.label!r}: seeds for {panel!r}, not its panel")
        for i, comparison in enumerate(self.comparisons):
            for side in (comparison.a, comparison.b):
                if side not in labels:
                    raise ValueError(f"comparisons.{i}: no arm labelled {side!r}")
            if comparison.claim == -1:
                comparison.claim = self.claim
        for panel, arms in self.paper.items():
            if panel not in self.panels:
                raise ValueError(f"paper: {panel!r} is not a study panel")
            for label in arms:
                if label not in labels:
                    raise ValueError(f"paper.{panel}: no arm labelled {label!r}")
        return self

    def arm(self, label: str) -> Arm:
        return next(a for a in self.arms if a.label == label)

    def arm_panels(self, arm: Arm) -> list[str]:
        return arm.panels or self.panels

    def arm_seeds(self, arm: Arm, panel: str) -> list[int]:
        if isinstance(arm.seeds, dict):
            return arm.seeds.get(panel, self.seeds)
        return arm.seeds or self.seeds

    def comparison_panels(self, comparison: Comparison) -> list[str]:
        both = [
            p
            for p in self.panels
            if p in self.arm_panels(self.arm(comparison.a))
            and p in self.arm_panels(self.arm(comparison.b))
        ]
        return [p for p in both if comparison.panels is None or p in comparison.panels]

    @cached_property
    def cells(self) -> list[Cell]:
        """Every run of the study, in the order they start: seed by seed (so a partial study
        holds whole seeds of every arm), then panel, then arm."""
        order = {s: i for i, s in enumerate(self.seeds)}
        cells = [
            Cell(panel, arm.label, seed)
            for arm in self.arms
            for panel in self.arm_panels(arm)
            for seed in self.arm_seeds(arm, panel)
        ]
        rank = {a.label: i for i, a in enumerate(self.arms)}
        return sorted(
            cells,
            key=lambda c: (
                order.get(c.seed, len(order)),
                c.seed,
                self.panels.index(c.panel),
                rank[c.arm],
            ),
        )

    def recipe(self, cell: Cell):
        """The resolved recipe of one cell (see the module docstring)."""
        from serlfd_cli.recipes import load_recipe, recipe_path
        from serlfd_cli.variants import for_variant, get_variant

        domain, agent = parse_panel(cell.panel)
        arm = self.arm(cell.arm)
        overrides = list(arm.set)
        if self.episodes is not None:
            overrides.insert(0, f"train.episodes={self.episodes}")
        recipe = load_recipe(recipe_path(domain, agent), profile=self.profile, overrides=overrides)
        return for_variant(recipe, get_variant(arm.variant), arm.label)


@dataclass(frozen=True, order=True)
class Cell:
    """One run of a study."""

    panel: str  # "<domain>/<agent>"
    arm: str  # the arm's label
    seed: int

    @property
    def domain(self) -> str:
        return self.panel.partition("/")[0]

    @property
    def agent(self) -> str:
        return self.panel.partition("/")[2]

    def __str__(self) -> str:
        return f"{self.panel} {self.arm} seed {self.seed}"


def study_path(name: str, studies: Path | None = None) -> Path:
    """``studies/<name>.yaml``; an unknown name is one line listing the known ones."""
    folder = studies or STUDIES_DIR
    path = folder / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in folder.glob("*.yaml"))) or "none"
        raise SerlfdError(f"no study named {name!r}; studies: {known}", path=folder, field="study")
    return path


def list_studies(studies: Path | None = None) -> list[Study]:
    return [load_study(p) for p in sorted((studies or STUDIES_DIR).glob("*.yaml"))]


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; a ``SerlfdError`` names the file and the dotted field."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SerlfdError("study file not found", path=path) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SerlfdError(f"not a readable YAML study ({first})", path=path) from None
    if not isinstance(data, dict):
        raise SerlfdError("a study must be a YAML mapping", path=path)
    try:
        study = Study.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or None
        message = err["msg"].removeprefix("Value error, ")
        raise SerlfdError(message, path=path, field=field) from None
    if study.name != path.stem:
        raise SerlfdError(f"must be the file's name {path.stem!r}", path=path, field="name")
    for cell in study.cells:  # every recipe resolves: a wrong override fails now
        try:
            study.recipe(cell)
        except SerlfdError as exc:
            arm = [a.label for a in study.arms].index(cell.arm)
            raise SerlfdError(
                f"{cell}: {exc.message}", path=path, field=f"arms.{arm}.set ({exc.field})"
            ) from None
    return study
