"""`serlfd train` on the smoke profile for every (domain, agent, variant) the paper uses."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from serlfd_cli.algorithm import Trainer
from serlfd_cli.grid.train import train
from serlfd_cli.recipes import recipe_path
from serlfd_cli.variants import VARIANTS, get_variant

PANELS = [
    ("robot-push-simple", "td3"),
    ("robot-push", "td3"),
    ("robot-remove-and-push", "td3"),
    ("robot-push-simple", "sac"),
    ("robot-push", "sac"),
    ("pacman", "sql"),
]


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("domain, agent", PANELS)
def test_smoke_training_finishes(tmp_path, domain, agent, variant, smoke_recipe):
    recipe = smoke_recipe(domain, agent)
    trainer_metrics = []
    summary = train(
        recipe,
        get_variant(variant),
        seed=3,
        run_dir=tmp_path,
        progress=lambda ep, m: trainer_metrics.append((ep, m)),
    )
    assert summary["episodes"] == recipe.train.episodes
    assert [ep for ep, _ in trainer_metrics] == list(range(1, recipe.train.episodes + 1))
    for _, metrics in trainer_metrics:
        assert all(np.isfinite(v) for v in metrics.values()), metrics
        assert 1 <= metrics["length"] <= recipe.train.max_episode_steps
        if get_variant(variant).uses_se:
            assert "se_loss" in metrics or "se_skipped" in metrics
    assert (tmp_path / "checkpoint.pt").exists()


def _history(rows):
    return [{k: v for k, v in m.items() if k != "steps_per_second"} for _, m in rows]


def test_same_seed_same_numbers(tmp_path, smoke_recipe):
    recipe = smoke_recipe()
    a, b = [], []
    train(
        recipe,
        get_variant("se"),
        seed=11,
        run_dir=tmp_path / "a",
        progress=lambda e, m: a.append((e, m)),
    )
    train(
        recipe,
        get_variant("se"),
        seed=11,
        run_dir=tmp_path / "b",
        progress=lambda e, m: b.append((e, m)),
    )
    assert _history(a) == _history(b)
    c = []
    train(
        recipe,
        get_variant("se"),
        seed=12,
        run_dir=tmp_path / "c",
        progress=lambda e, m: c.append((e, m)),
    )
    assert _history(a) != _history(c)


def test_shaped_reward_uses_current_senet(tmp_path, smoke_recipe):
    """Shaping is recomputed at sampling time: changing the SE-Net changes the batch's rewards."""
    recipe = smoke_recipe("robot-push-simple", "td3", "shaping.nonpositive=false")
    trainer = Trainer(recipe, get_variant("se"), seed=5)
    trainer.setup()
    state = trainer.rng.np.bit_generator.state
    batch1, _ = trainer.agent_batch(16)
    with torch.no_grad():
        for param in trainer.explainer.net.parameters():
            param.add_(0.5)
    trainer.rng.np.bit_generator.state = state
    batch2, _ = trainer.agent_batch(16)
    assert torch.equal(batch1.x, batch2.x)
    assert not torch.allclose(batch1.r1, batch2.r1)
    assert not torch.allclose(batch1.z, batch2.z)  # u is in the state of the +SE variant


def test_rlfd_state_and_reward_have_no_utilities(tmp_path, smoke_recipe):
    trainer = Trainer(smoke_recipe(), get_variant("rlfd"), seed=5)
    trainer.setup()
    batch, idx = trainer.agent_batch(8)
    assert batch.z.shape[1] == len(trainer.predicate_names)
    torch.testing.assert_close(batch.r1, torch.as_tensor(trainer.replay.r[idx]))


def test_cli_train_smoke_and_bad_recipe(tmp_path, serlfd, smoke_train):
    ok = serlfd(
        *smoke_train,
        *("--domain", "robot-push-simple", "--agent", "td3", "--variant", "rlfd"),
        *("--results", tmp_path, "--seed", "1"),
    )
    assert ok.returncode == 0, ok.stderr
    assert "final 100-episode score" in ok.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        recipe_path("robot-push", "td3")
        .read_text()
        .replace("  batch_size: 64", "  batch_size: lots")
    )
    err = serlfd("train", "--domain", "robot-push", "--recipe", bad, "--profile", "paper")
    assert err.returncode == 2
    lines = err.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "train.batch_size" in lines[0]
    unknown = serlfd("train", "--domain", "atari")
    assert unknown.returncode == 2 and "unknown domain 'atari'" in unknown.stderr
    assert "Traceback" not in err.stderr + unknown.stderr


def test_the_algorithm_imports_no_tracking_and_no_plotting():
    code = (
        "import sys, serlfd_cli.algorithm.loop, serlfd_cli.grid.checkpoints\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mlflow', 'rerun', 'matplotlib')"
        " or m.startswith(('serlfd_cli.tracking', 'serlfd_cli.plots'))))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
