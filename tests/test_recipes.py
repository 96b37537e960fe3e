"""Recipes load with their profiles, and every kind of bad field is one error naming file and field."""

from pathlib import Path

import pytest

from serlfd_cli.errors import SerlfdError
from serlfd_cli.recipes import PROFILES, RECIPES_DIR, load_recipe, recipe_path

RECIPES = sorted(RECIPES_DIR.glob("*.yaml"))


def test_one_recipe_per_paper_panel():
    names = {p.stem for p in RECIPES}
    assert names == {
        "robot-push-simple_td3",
        "robot-push_td3",
        "robot-remove-and-push_td3",
        "robot-push-simple_sac",
        "robot-push_sac",
        "pacman_sql",
    }


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.stem)
@pytest.mark.parametrize("profile", PROFILES)
def test_recipes_validate(path, profile):
    recipe = load_recipe(path, profile=profile)
    domain, agent = path.stem.split("_")
    assert (recipe.domain, recipe.agent) == (domain, agent)
    assert recipe.agent_config is not None
    if profile == "paper":
        assert recipe.train.batch_size == 64
        if agent == "td3":
            assert recipe.replay.alpha == 0.3 and recipe.replay.n_step == 5
            assert recipe.td3.hidden in ([400, 300], (400, 300))


def test_paper_values_for_td3_push():
    r = load_recipe(recipe_path("robot-push", "td3"), profile="paper")
    assert r.train.episodes == 3000
    assert r.replay.capacity == 200_000
    assert r.senet.lr == 1e-3
    assert r.td3.lr_actor == 3e-4 and r.td3.tau == 1e-3
    assert r.shaping.scale == 0.05


def test_overrides_apply_after_profile():
    r = load_recipe(
        recipe_path("robot-push", "td3"),
        profile="smoke",
        overrides=["train.episodes=7", "shaping.scale=0.5"],
    )
    assert r.train.episodes == 7
    assert r.shaping.scale == 0.5
    assert r.train.batch_size == 16  # from the smoke profile


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


GOOD = (RECIPES_DIR / "robot-push_td3.yaml").read_text()


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda s: s.replace("  batch_size: 64", "  batch_sise: 64"), "train.batch_sise"),
        (lambda s: s.replace("  batch_size: 64", "  batch_size: many"), "train.batch_size"),
        (lambda s: s.replace("  episodes: 3000", "  episodes: -5"), "train.episodes"),
        (lambda s: s.replace("agent: td3", "agent: ppo"), "agent"),
        (lambda s: s.replace("domain: robot-push", "domain: atari"), "domain"),
        (lambda s: s.replace("  lr: 1.0e-3", "  lr: fast"), "senet.lr"),
        (lambda s: s + "\nbogus_section: 1\n", "bogus_section"),
    ],
)
def test_bad_field_is_named(tmp_path, mutate, field):
    path = _write(tmp_path, mutate(GOOD))
    with pytest.raises(SerlfdError) as info:
        load_recipe(path, profile="paper")
    assert info.value.field == field
    line = info.value.line()
    assert str(path) in line and field in line and "\n" not in line


def test_bad_override_and_profile_and_yaml(tmp_path):
    path = recipe_path("robot-push", "td3")
    with pytest.raises(SerlfdError, match="train.episods"):
        load_recipe(path, profile="paper", overrides=["train.episods=3"])
    with pytest.raises(SerlfdError, match="profile"):
        load_recipe(path, profile="huge")
    with pytest.raises(SerlfdError, match="not a readable YAML"):
        load_recipe(_write(tmp_path, "train: [unclosed"), profile="paper")
    with pytest.raises(SerlfdError, match="not found"):
        load_recipe(tmp_path / "missing.yaml")
    with pytest.raises(SerlfdError, match="unknown domain"):
        recipe_path("atari", "td3")


@pytest.mark.parametrize(
    "stem, profile, digest",
    [
        ("robot-push-simple_td3", "quick", "f94de536b2dc3375"),
        ("robot-push_sac", "smoke", "eba6761e0bdab0a1"),
        ("robot-push-simple_sac", "quick", "1393c435fc3d104e"),  # issue 16's grid
        ("robot-push_sac", "quick", "61b26b2a67ed38c8"),
        ("robot-remove-and-push_td3", "paper", "ccd2f49c66e8139c"),
        ("pacman_sql", "paper", "3b0bb3b5ce38c716"),
    ],
)
def test_recipe_digests_stay_those_of_the_tracked_runs(stem, profile, digest):
    """Finished runs are found again by their recipe's digest: a refactor must not move it."""
    assert load_recipe(RECIPES_DIR / f"{stem}.yaml", profile=profile).digest() == digest


def test_every_profile_is_checked_and_an_error_names_where_the_value_was_written(tmp_path):
    """A bad value in a profile not asked for is still refused, named by its profile; one that a
    profile would replace is refused where the file wrote it (issue 26)."""
    bad_profile = _write(
        tmp_path, GOOD.replace("    train.episodes: 1000", "    train.episodes: 0")
    )
    with pytest.raises(SerlfdError) as info:
        load_recipe(bad_profile, profile="smoke")
    assert info.value.field == "profiles.quick.train.episodes"
    hidden = _write(tmp_path, GOOD.replace("  batch_size: 64", "  batch_size: lots"))
    with pytest.raises(SerlfdError) as info:
        load_recipe(hidden, profile="smoke")  # smoke sets train.batch_size: 16
    assert info.value.field == "train.batch_size" and str(hidden) in info.value.line()
    with pytest.raises(SerlfdError) as info:
        load_recipe(recipe_path("push"), profile="smoke", overrides=["train.batch_size=x"])
    assert info.value.field == "--set" and info.value.path is None
    assert info.value.line().startswith("--set: train.batch_size=x: ")
