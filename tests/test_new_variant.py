"""A variant the package has never heard of, with a reward of its own, defined entirely here:
register both, and train the variant through the CLI, without touching ``serlfd_cli/``.

``se-optimistic``: TD3fD+SE (<s,p,u>, the r-free logit), but the agent's reward is the
environment's plus the *positive* part of the SE-Net's potential difference, bounded as Eq. 5's
term is (``min(scale * clip(h(s') - h(s)), 0)`` keeps the negative part; this keeps the other).
"""

from __future__ import annotations

import pytest
import torch

from serlfd_cli.explain.rewards import EnvReward, register_reward, unregister_reward
from serlfd_cli.explain.shaping import ShapingConfig
from serlfd_cli.variants import VARIANTS, Variant, register_variant, unregister_variant

SMOKE = ("--domain", "robot-push-simple", "--profile", "smoke", "--no-track", "--seed", "3")


class OptimisticShaping(EnvReward):
    """r + max(scale * clip(h(s') - h(s), -c, c), 0)."""

    needs_h = True

    def __init__(self, shaping: ShapingConfig):
        self.shaping = shaping
        self.calls = 0

    @property
    def before_shaping(self) -> EnvReward:
        return EnvReward()

    def __call__(self, r, h_s, h_next, log_q=None, rhat=None):
        self.calls += 1
        c = self.shaping.clip
        term = torch.clamp(self.shaping.scale * torch.clamp(h_next - h_s, -c, c), min=0.0)
        return r + term, term


@pytest.fixture
def optimistic():
    built: list[OptimisticShaping] = []

    def build(shaping):
        built.append(OptimisticShaping(shaping))
        return built[-1]

    register_reward("optimistic", build)
    variant = register_variant(
        Variant(
            "se-optimistic",
            "{agent}fD+SE (optimistic)",
            "#117733",
            True,
            True,
            "optimistic",
            "r-free",
        )  # fmt: skip
    )
    yield variant, built
    unregister_variant("se-optimistic")
    unregister_reward("optimistic")


def test_it_trains_through_the_cli_on_its_own_reward(optimistic, cli, tmp_path):
    variant, built = optimistic
    assert "se-optimistic" in VARIANTS
    out = cli("train", *SMOKE, "--variant", "se-optimistic", "--results", tmp_path)
    assert out.exit_code == 0, (out.output, out.exception)
    assert built and built[-1].calls > 0  # the trainer's reward object: this file's kind
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert "se-optimistic" in run_dir.name
    listed = cli("runs", "--results", tmp_path, "--format", "csv")
    assert listed.exit_code == 0


def test_a_variant_of_an_unknown_reward_is_one_line_naming_it(cli, tmp_path):
    register_variant(Variant("se-nowhere", "{agent}fD+SE (nowhere)", "#000000", True, True,
                             "nowhere", "r-free"))  # fmt: skip
    try:
        out = cli("train", *SMOKE, "--variant", "se-nowhere", "--results", tmp_path)
    finally:
        unregister_variant("se-nowhere")
    # (in this process the CLI's main() is not there to turn the error into exit 2 and a line)
    assert "unknown reward kind 'nowhere'" in str(out.exception), out.output
    assert not (tmp_path / "runs").exists()  # refused before anything was written


def test_a_variant_is_registered_once_and_by_a_plain_name():
    with pytest.raises(ValueError, match="already registered"):
        register_variant(VARIANTS["se"])
    with pytest.raises(Exception, match="label"):
        register_variant(Variant("Bad Name", "x", "#000000", False, False, "env"))
