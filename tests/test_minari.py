"""Demonstrations to Minari and back: every episode and step equal, the env recoverable, training
on an imported dataset. Minari's datasets live in the test's tmp folder (MINARI_DATASETS_PATH)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from serlfd_cli.demos.format import DEMOS_ROOT, episode_paths, is_robot, load_demos  # noqa: E402
from serlfd_cli.demos.minari import (  # noqa: E402
    META_ATTR,
    export_minari,
    import_minari,
)
from serlfd_cli.envs import DOMAINS, env_id  # noqa: E402
from serlfd_cli.errors import SerlfdError  # noqa: E402

HOME_MINARI = Path.home() / ".minari"


@pytest.fixture(autouse=True)
def minari_home(tmp_path, monkeypatch):
    """Minari's default root points into tmp; nothing is ever written to ~/.minari."""
    existed = HOME_MINARI.exists()
    home = tmp_path / "minari-home"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(home))
    yield home
    assert HOME_MINARI.exists() == existed, "a test wrote into ~/.minari"


def _states(traj):
    """The T+1 observations of a demo, as the env gives them."""
    x = np.concatenate([traj.x, traj.x2[-1:]])
    p = np.concatenate([traj.p, traj.p2[-1:]])
    return x, p


def _compare_episode(traj, episode, metadata, where: str) -> None:
    T = len(traj)
    assert len(episode) == T, where
    x, p = _states(traj)
    if is_robot(traj.domain):
        obs = episode.observations
        assert obs.shape == (T + 1, x.shape[1] + p.shape[1]) and obs.dtype == np.float32, where
        for t in range(T + 1):  # every step: the state and its predicates
            np.testing.assert_array_equal(obs[t, : x.shape[1]], x[t], err_msg=f"{where} t={t}")
            np.testing.assert_array_equal(obs[t, x.shape[1] :], p[t], err_msg=f"{where} t={t}")
    else:
        frames, preds = episode.observations["frames"], episode.observations["predicates"]
        assert frames.dtype == np.uint8 and frames.shape == (T + 1, *traj.x.shape[1:]), where
        for t in range(T + 1):
            np.testing.assert_array_equal(frames[t], x[t], err_msg=f"{where} t={t}")
            np.testing.assert_array_equal(preds[t], p[t], err_msg=f"{where} t={t}")
    for t in range(T):
        np.testing.assert_array_equal(episode.actions[t], traj.a[t], err_msg=f"{where} a t={t}")
        assert episode.rewards[t] == traj.r[t], f"{where} r t={t}"
        assert bool(episode.terminations[t]) == bool(traj.terminated[t]), f"{where} t={t}"
        assert bool(episode.truncations[t]) == bool(traj.truncated[t]), f"{where} t={t}"
    assert episode.actions.dtype == traj.a.dtype, where
    np.testing.assert_array_equal(episode.infos["predicates"], p, err_msg=where)
    assert list(episode.infos["is_success"]) == [False] * T + [traj.success], where
    assert int(metadata["seed"]) == traj.meta.seed, where
    if traj.meta.reset_options:
        assert metadata["options"] == traj.meta.reset_options, where
    assert json.loads(metadata[META_ATTR]) == json.loads(traj.meta.to_json()), where


@pytest.mark.parametrize("domain", DOMAINS)
def test_round_trip_every_episode_and_step(domain, tmp_path):
    trajs = load_demos(domain)
    root = tmp_path / "datasets"
    result = export_minari(domain, root)
    assert result.dataset_id == f"serlfd/{domain}/demos-v0"
    assert result.path == root / result.dataset_id and (result.path / "data").is_dir()
    assert not [p for p in root.iterdir() if p.name.startswith(".")], "staging left behind"

    os.environ["MINARI_DATASETS_PATH"] = str(root)  # as a user would load it
    dataset = minari.load_dataset(result.dataset_id)
    n_steps = sum(len(t) for t in trajs)
    assert (dataset.total_episodes, dataset.total_steps) == (len(trajs), n_steps)
    assert (result.episodes, result.steps) == (len(trajs), n_steps)
    assert dataset.env_spec.id == env_id(domain)
    assert dataset.spec.minari_version == minari.__version__
    metadatas = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
    episodes = list(dataset.iterate_episodes())
    assert len(episodes) == len(trajs)
    for i, (traj, episode, metadata) in enumerate(zip(trajs, episodes, metadatas, strict=True)):
        _compare_episode(traj, episode, metadata, f"{domain} episode {i}")
    meta = dataset.storage.metadata
    assert meta["serlfd_predicate_names"] == list(DOMAINS[domain].predicate_names)
    assert "predicate" in meta["description"] and meta["jpeg_encoding"] is False
    print(f"{domain}: {dataset.total_episodes} episodes, {dataset.total_steps} steps equal")

    # ... and back: the same files, arrays and meta records
    out = tmp_path / "imported" / domain
    back = import_minari(result.dataset_id, out, root=root)
    assert back.exact == len(trajs) and back.steps == n_steps and back.domain == domain
    original = episode_paths(DEMOS_ROOT / domain)
    assert [p.name for p in back.paths] == [p.name for p in original]
    for traj, again in zip(trajs, load_demos(out, expected_domain=domain), strict=True):
        assert again.meta == traj.meta
        for name, arr in traj.arrays().items():
            got = getattr(again, name)
            assert got.dtype == arr.dtype, name
            np.testing.assert_array_equal(got, arr, err_msg=name)


def test_recover_environment_replays_the_dataset(tmp_path):
    """A fresh interpreter that never imports serlfd_cli itself: the env spec is enough."""
    root = tmp_path / "datasets"
    result = export_minari("robot-push-simple", root)
    code = textwrap.dedent(
        f"""
        import numpy as np
        import minari
        dataset = minari.load_dataset({result.dataset_id!r})
        env = dataset.recover_environment()
        assert env.spec.id == "serlfd/RobotPushSimple-v0", env.spec.id
        meta = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
        steps = 0
        for episode, m in zip(dataset.iterate_episodes(), meta):
            obs, info = env.reset(seed=int(m["seed"]), options=m["options"])
            np.testing.assert_allclose(obs, episode.observations[0], atol=1e-4)
            for t, action in enumerate(episode.actions):
                obs, r, term, trunc, info = env.step(action)
                np.testing.assert_allclose(obs, episode.observations[t + 1], atol=1e-4)
                np.testing.assert_array_equal(info["predicates"], episode.infos["predicates"][t + 1])
                assert abs(r - episode.rewards[t]) < 1e-4
                assert (term, trunc) == (episode.terminations[t], episode.truncations[t])
                steps += 1
            assert info["is_success"]
        print("replayed", dataset.total_episodes, steps)
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MINARI_DATASETS_PATH": str(root)},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[-3:] == ["replayed", "8", "140"]


def _foreign_dataset(domain: str, root: Path, *, with_success: bool, seeds: bool):
    """Our shipped demos as another library would write them: Minari's own API, no serlfd meta."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers = []
    for i, traj in enumerate(load_demos(domain)):
        x, p = _states(traj)
        obs = np.concatenate([x, p], axis=1) if is_robot(domain) else {"frames": x, "predicates": p}
        infos = {"predicates": p}
        if with_success:
            infos["is_success"] = np.array([False] * len(traj) + [True])
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=traj.meta.seed if seeds else None,
                options=traj.meta.reset_options,
                observations=obs,
                actions=traj.a.astype(np.float64) if is_robot(domain) else traj.a,
                rewards=traj.r.astype(np.float64),
                terminations=traj.terminated,
                truncations=traj.truncated,
                infos=infos,
            )
        )
    import warnings

    os.environ["MINARI_DATASETS_PATH"] = str(root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.create_dataset_from_buffers(
            f"other/{domain}-v1", buffers, env=env_id(domain), algorithm_name="other"
        )


@pytest.mark.parametrize("domain", ["robot-push", "pacman"])
def test_import_a_dataset_serlfd_did_not_write(domain, tmp_path):
    root = tmp_path / "datasets"
    _foreign_dataset(domain, root, with_success=True, seeds=True)
    out = tmp_path / "demos"
    result = import_minari(f"other/{domain}-v1", out, root=root)
    assert result.exact == 0
    trajs = load_demos(domain)
    again = load_demos(out, expected_domain=domain)
    assert len(again) == len(trajs)
    for traj, got in zip(trajs, again, strict=True):
        for name in ("x", "p", "a", "r", "x2", "p2", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(got, name), getattr(traj, name), err_msg=name)
            assert getattr(got, name).dtype == getattr(traj, name).dtype, name
        m = got.meta
        assert m.collected_by == "minari" and m.success and m.seed == traj.meta.seed
        assert m.keys == traj.meta.keys  # each unit action is the key that typed it
        assert m.colour_layout == traj.meta.colour_layout
        assert m.env_version == traj.meta.env_version


def test_foreign_dataset_without_seeds_or_success_info(tmp_path):
    root = tmp_path / "datasets"
    _foreign_dataset("robot-push-simple", root, with_success=False, seeds=False)
    out = tmp_path / "demos"
    import_minari("other/robot-push-simple-v1", out, root=root)
    got = load_demos(out)
    assert [t.meta.seed for t in got] == list(range(len(got)))  # the episode index
    assert all(t.meta.success for t in got)  # every episode ends terminated


def test_imported_dataset_trains_an_agent(tmp_path, serlfd, smoke_train):
    root = tmp_path / "datasets"
    _foreign_dataset("robot-push-simple", root, with_success=True, seeds=True)
    env = {**os.environ, "MINARI_DATASETS_PATH": str(root), "MLFLOW_TRACKING_URI": ""}
    demos = tmp_path / "from-minari"
    proc = serlfd("import-demos", "other/robot-push-simple-v1", "--out", demos, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "8 episodes, 140 steps of robot-push-simple" in proc.stdout
    results = tmp_path / "results"
    proc = serlfd(
        *smoke_train,
        *("--domain", "robot-push-simple", "--results", results, "--demos", demos),
        timeout=600,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run_dir,) = (results / "runs").iterdir()
    info = json.loads((run_dir / "run.json").read_text())
    assert info["demos"] == str(demos.resolve())


def test_cli_export_and_its_errors(tmp_path, serlfd):
    root = tmp_path / "datasets"
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "unused")}
    ok = serlfd(
        *("export-demos", DEMOS_ROOT / "pacman", "--to", "minari", "--out", root),
        *("--name", "mine/pacman-v3"),
        env=env,
    )
    assert ok.returncode == 0, ok.stderr
    assert "5 episodes, 86 steps" in ok.stdout and (root / "mine" / "pacman-v3" / "data").is_dir()
    assert not (tmp_path / "unused").exists()  # --out wins over MINARI_DATASETS_PATH
    robot = serlfd(
        *("export-demos", DEMOS_ROOT / "robot-push-simple", "--to", "minari", "--out", root),
        *("--name", "mine/push-simple-v0"),
        env=env,
    )
    assert robot.returncode == 0, robot.stderr
    assert "pybullet build time" not in robot.stdout + robot.stderr  # not even at exit
    for args, words in (
        (("export-demos", "pacman", "--out", str(root), "--name", "mine/pacman-v3"), "already"),
        (("export-demos", "pacman", "--out", str(root), "--name", "no version"), "dataset id"),
        (("export-demos", "pacman", "--to", "parquet", "--out", str(root)), "unknown format"),
        (("export-demos", str(tmp_path / "nothing"), "--out", str(root)), "no such"),
        (("import-demos", "mine/pacman-v9", "--root", str(root), "--out", "x"), "no Minari"),
    ):
        bad = serlfd(*args, env=env)
        assert bad.returncode == 2, (args, bad.stderr)
        assert bad.stderr.count("\n") == 1 and words in bad.stderr, (args, bad.stderr)


def test_import_refuses_a_non_serlfd_env_and_a_full_folder(tmp_path):
    import gymnasium as gym
    from minari.data_collector.episode_buffer import EpisodeBuffer

    root = tmp_path / "datasets"
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    buffer = EpisodeBuffer(
        id=0,
        observations=np.zeros((3, 4), dtype=np.float32),
        actions=np.zeros(2, dtype=np.int64),
        rewards=np.ones(2),
        terminations=np.array([False, True]),
        truncations=np.array([False, False]),
    )
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers("cart/pole-v0", [buffer], env=gym.make("CartPole-v1"))
    with pytest.raises(SerlfdError, match="not a serlfd env; give --domain"):
        import_minari("cart/pole-v0", tmp_path / "a", root=root)
    with pytest.raises(SerlfdError, match="observations"):
        import_minari("cart/pole-v0", tmp_path / "a", root=root, domain="robot-push")
    assert not (tmp_path / "a").exists()  # checked before anything is written

    export_minari("robot-push-simple", root)
    with pytest.raises(SerlfdError, match="recorded in serlfd/RobotPushSimple-v0"):
        import_minari(
            "serlfd/robot-push-simple/demos-v0", tmp_path / "b", root=root, domain="pacman"
        )
    import_minari("serlfd/robot-push-simple/demos-v0", tmp_path / "b", root=root)
    with pytest.raises(SerlfdError, match="already holds demonstrations"):
        import_minari("serlfd/robot-push-simple/demos-v0", tmp_path / "b", root=root)
    # a dataset folder works as well as an id
    folder = root / "serlfd" / "robot-push-simple" / "demos-v0"
    assert len(import_minari(str(folder), tmp_path / "c").paths) == 8


def test_failed_export_leaves_nothing(tmp_path, monkeypatch):
    root = tmp_path / "datasets"

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        export_minari("robot-push-simple", root)
    assert list(root.iterdir()) == []
