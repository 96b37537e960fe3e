"""The demonstrations every arm trains from: demos/robot-push if recorded, else scripted ones."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .settings import DOMAIN


def find_or_make_demos(tmp: Path, n: int = 4) -> tuple[Path, str]:
    from serlfd_cli.demos.format import DEMOS_ROOT, episode_paths

    folder = DEMOS_ROOT / DOMAIN
    if folder.is_dir() and episode_paths(folder):
        # a snapshot: every arm sees the same episodes even while demos are being recorded
        out = tmp / "demos" / DOMAIN
        out.mkdir(parents=True, exist_ok=True)
        paths = episode_paths(folder)
        for path in paths:
            shutil.copy2(path, out / path.name)
        return out, f"{folder} ({len(paths)} episodes, copied)"
    from serlfd_cli.demos.format import DemoMeta, Trajectory, save_trajectory
    from serlfd_cli.envs import make_env, split_observation
    from serlfd_cli.envs.robot_env import ROBOT_KEYMAP
    from serlfd_cli.envs.robot_expert import robot_expert_key

    out = tmp / "demos" / DOMAIN
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(DOMAIN)
    n_pred = len(env.unwrapped.predicate_names)
    opts = {"colour_layout": "blue_on_L1"}
    made = seed = 0
    while made < n and seed < 50:
        obs, info = env.reset(seed=seed, options=opts)
        rows: dict[str, list] = {
            k: [] for k in ("x", "p", "a", "r", "x2", "p2", "terminated", "truncated")
        }
        keys = []
        while True:
            key = robot_expert_key(env.unwrapped)
            a = ROBOT_KEYMAP[key]
            keys.append(key)
            x, p = split_observation(obs, n_pred)
            obs, r, term, trunc, info = env.step(a)
            x2, p2 = split_observation(obs, n_pred)
            for k, v in zip(rows, (x, p, a, r, x2, p2, term, trunc), strict=True):
                rows[k].append(v)
            if term or trunc:
                break
        if info["is_success"]:
            arr = {k: np.asarray(v) for k, v in rows.items()}
            for k in ("a", "p", "p2", "r"):
                arr[k] = arr[k].astype(np.float32)
            meta = DemoMeta(
                domain=DOMAIN,
                env_id=env.spec.id,
                env_version=env.unwrapped.ENV_VERSION,
                predicate_names=tuple(env.unwrapped.predicate_names),
                colour_layout="blue_on_L1",
                seed=seed,
                collected_by="scripted-keys",
                keys=tuple(keys),
                success=True,
                reset_options=opts,
            )
            save_trajectory(Trajectory(meta=meta, **arr), out / f"ep_{made:03d}.npz")
            made += 1
        seed += 1
    env.close()
    return out, f"{made} scripted demonstrations in a temp folder (demos/{DOMAIN} is empty)"
