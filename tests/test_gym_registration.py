"""`import serlfd_cli` registers the envs; the README's Stable-Baselines3 snippet runs."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
IDS = (
    "serlfd/RobotPushSimple-v0",
    "serlfd/RobotPush-v0",
    "serlfd/RobotRemoveAndPush-v0",
    "serlfd/Pacman-v0",
)


def _python(code: str, cwd: Path, timeout: int = 300) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter, so that nothing imported by the tests helps it."""
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_import_package_registers_every_env_and_stays_light(tmp_path):
    code = textwrap.dedent(
        f"""
        import sys
        import gymnasium as gym
        ids = {IDS!r}
        assert not any(i in gym.registry for i in ids), "registered before the import"
        import serlfd_cli
        assert all(i in gym.registry for i in ids), sorted(gym.registry)
        assert "pybullet" not in sys.modules and "torch" not in sys.modules
        for i in ids:
            env = gym.make(i)
            obs, info = env.reset(seed=3)
            assert env.observation_space.contains(obs), i
            assert len(info["predicate_names"]) == len(info["predicates"]), i
            env.close()
        print("ok", len([i for i in gym.registry if i.startswith("serlfd/")]))
        """
    )
    proc = _python(code, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["ok", "4"]


def test_one_registration_loop():
    """The ids are registered in one place: the domain registry's ``register_domain``."""
    callers = [
        p.relative_to(ROOT).as_posix()
        for p in (ROOT / "serlfd_cli").rglob("*.py")
        if re.search(r"\b(gym|gymnasium)\.register\(", p.read_text())
    ]
    assert callers == ["serlfd_cli/envs/registry.py"]


def test_module_prefix_make_needs_no_import(tmp_path):
    proc = _python(
        "import gymnasium as gym\n"
        "env = gym.make('serlfd_cli:serlfd/RobotPush-v0')\n"
        "print(env.spec.id)\n",
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "serlfd/RobotPush-v0"


def readme_snippet(name: str) -> str:
    text = (ROOT / "README.md").read_text()
    match = re.search(rf"<!-- snippet: {name}\b[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert match, f"no `{name}` snippet in README.md"
    return match.group(1)


def test_readme_snippet_is_found_and_uses_the_registered_id():
    code = readme_snippet("sb3")
    assert "import serlfd_cli" in code
    assert 'gym.make("serlfd/RobotPushSimple-v0")' in code


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("stable_baselines3") is None,
    reason="Stable-Baselines3 is not installed (pip install -e '.[bench]')",
)
def test_readme_sb3_snippet_runs(tmp_path):
    code = readme_snippet("sb3")
    # The README trains for 20,000 steps; the test runs the same lines for a few hundred.
    code, n_total = re.subn(r"total_timesteps=[\d_]+", "total_timesteps=150", code)
    code, n_starts = re.subn(r"learning_starts=[\d_]+", "learning_starts=100", code)
    assert (n_total, n_starts) == (1, 1), "the snippet's sizes moved: update this test"
    code = code.replace("verbose=1", "verbose=0")
    code += "\nassert env.action_space.contains(action), action\nprint('snippet ok')\n"
    proc = _python(code, tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "snippet ok"
    assert "is_block_pushed" in proc.stdout  # the predicate names printed by the snippet
