"""train.precision: bf16 where it pays, fp32 untouched, and the guard for CPUs without bf16."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from serlfd_cli.algorithm import Trainer, precision
from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid.train import train
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.variants import get_variant

HAS_BF16 = bool(set(precision.BF16_CPU_FLAGS) & precision.cpu_flags())


def test_fp32_is_the_default_and_leaves_the_digest_alone():
    path = recipe_path("robot-push-simple", "td3")
    default = load_recipe(path, "smoke")
    assert default.train.precision == "fp32"
    assert load_recipe(path, "smoke", ["train.precision=fp32"]).digest() == default.digest()
    assert load_recipe(path, "smoke", ["train.precision=bf16"]).digest() != default.digest()
    with pytest.raises(SerlfdError) as err:
        load_recipe(path, "smoke", ["train.precision=fp16"])
    assert "train.precision" in err.value.line()


def test_fp32_installs_no_hook(tmp_path):
    recipe = load_recipe(recipe_path("pacman", "sql"), "smoke")
    trainer = Trainer(recipe, get_variant("se"), seed=1)
    for net in [*trainer.agent._nets.values(), trainer.explainer.net]:
        assert not net._forward_hooks and not net._forward_pre_hooks


def test_bf16_runs_the_cnns_and_the_senet_and_hands_back_fp32(tmp_path):
    recipe = load_recipe(recipe_path("pacman", "sql"), "smoke", ["train.precision=bf16"])
    trainer = Trainer(recipe, get_variant("se"), seed=1)
    assert trainer.agent.q._forward_hooks and trainer.agent.q_target._forward_hooks
    assert trainer.explainer.net._forward_hooks
    frames = torch.zeros((4, *trainer.x_shape), dtype=torch.uint8)
    u = trainer.explainer.utilities(frames)
    assert u.dtype == torch.float32
    z = torch.zeros((4, trainer.agent_state.z_dim(len(trainer.predicate_names))))
    assert trainer.agent.q(frames, z).dtype == torch.float32
    for p in trainer.agent.q.parameters():  # master weights stay fp32
        assert p.dtype == torch.float32
    robot = load_recipe(recipe_path("robot-push-simple", "td3"), "smoke", ["train.precision=bf16"])
    robot_trainer = Trainer(robot, get_variant("se-rfree"), seed=1)
    for net in robot_trainer.agent._nets.values():  # 64-row MLP updates: slower in bf16, left
        assert not net._forward_hooks
    assert robot_trainer.explainer.net._forward_hooks


def test_the_hooks_follow_a_deepcopy_and_the_device():
    seen = []

    class Recording(torch.autocast):
        def __init__(self, device_type, *args, **kwargs):
            seen.append(device_type)
            super().__init__("cpu", *args, **kwargs)

    net = nn.Sequential(nn.Linear(3, 4))
    precision.in_bf16(net, "cuda")
    twin = copy.deepcopy(net)
    original = torch.autocast
    torch.autocast = Recording
    try:
        assert twin(torch.ones(2, 3)).dtype == torch.float32
        net(torch.ones(2, 3))
    finally:
        torch.autocast = original
    assert seen == ["cuda", "cuda"]  # the device's own autocast: cpu here, cuda on a GPU


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_bf16_on_cuda():
    net = precision.in_bf16(nn.Sequential(nn.Linear(3, 4)).cuda(), "cuda")
    assert net(torch.ones(2, 3, device="cuda")).dtype == torch.float32


@pytest.mark.skipif(not HAS_BF16, reason="this CPU has no bf16 units")
@pytest.mark.parametrize(
    "domain, agent, variant",
    [
        ("robot-push-simple", "td3", "se-rfree"),
        ("robot-push-simple", "sac", "se"),
        ("pacman", "sql", "se"),
    ],
)
def test_a_bf16_smoke_run_on_every_agent(tmp_path, domain, agent, variant):
    recipe = load_recipe(recipe_path(domain, agent), "smoke", ["train.precision=bf16"])
    summary = train(recipe, get_variant(variant), 3, tmp_path / "run", profile="smoke")
    assert summary["episodes"] == 2 and summary["score_100"] == summary["score_100"]


def test_a_cpu_without_bf16_units_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.setenv(precision.CPU_FLAGS_ENV, "fpu sse2 avx2 avx512f")
    with pytest.raises(SerlfdError, match="no bfloat16 units") as err:
        precision.check_bf16("bf16", "cpu")
    assert err.value.field == "train.precision"
    precision.check_bf16("fp32", "cpu")  # fp32 needs nothing
    monkeypatch.setenv(precision.CPU_FLAGS_ENV, "avx2 amx_bf16")
    precision.check_bf16("bf16", "cpu")
    results = tmp_path / "results"
    env = os.environ | {precision.CPU_FLAGS_ENV: "fpu sse2 avx2"}
    out = subprocess.run(
        [
            str(Path(sys.executable).with_name("serlfd")),
            *("train", "--domain", "robot-push-simple", "--profile", "smoke"),
            *("--set", "train.precision=bf16", "--results", str(results)),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "no bfloat16 units" in lines[0] and "train.precision" in lines[0]
    assert not results.exists()
