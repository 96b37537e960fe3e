"""Demonstration format v1: round trip, one clear error per kind of bad file, atomic writes, and the
shipped demos (counts, replay to success in their envs, predicates equal to the env's)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from serlfd_cli.demos import format as demos_mod
from serlfd_cli.demos.format import (
    DEMOS_ROOT,
    DemoMeta,
    Trajectory,
    episode_paths,
    load_demos,
    load_trajectory,
    next_episode_path,
    save_trajectory,
)
from serlfd_cli.envs import DOMAINS
from serlfd_cli.errors import SerlfdError

SHIPPED_COUNTS = {
    "robot-push-simple": 8,
    "robot-push": 15,
    "robot-remove-and-push": 16,
    "pacman": 5,
}


def make_traj(
    domain: str = "robot-push-simple", T: int = 6, frames: bool = False, seed: int = 0
) -> Trajectory:
    rng = np.random.default_rng(seed)
    n = len(DOMAINS[domain].predicate_names)
    if domain == "pacman":
        xs = rng.integers(0, 256, size=(T + 1, 9, 36, 100), dtype=np.uint8)
        a = rng.integers(0, 5, size=T).astype(np.int64)
        keys = tuple("wsad "[int(i)] for i in a)
        layout = None
    else:
        xs = rng.normal(size=(T + 1, 12)).astype(np.float32)
        a = np.zeros((T, 4), np.float32)
        a[np.arange(T), rng.integers(0, 4, size=T)] = 1.0
        keys = tuple("w" for _ in range(T))
        layout = "blue_on_L1"
    ps = np.where(rng.random((T + 1, n)) > 0.5, 1.0, -1.0).astype(np.float32)
    terminated = np.zeros(T, bool)
    terminated[-1] = True
    meta = DemoMeta(
        domain=domain,
        env_id=f"serlfd/{domain}-v1",
        env_version=1,
        predicate_names=DOMAINS[domain].predicate_names,
        colour_layout=layout,
        seed=7,
        reset_options={"colour_layout": layout} if layout else None,
        collected_by="scripted-keys",
        keys=keys,
        success=True,
    )
    return Trajectory(
        x=xs[:-1],
        p=ps[:-1],
        a=a,
        r=rng.normal(size=T).astype(np.float32),
        x2=xs[1:],
        p2=ps[1:],
        terminated=terminated,
        truncated=np.zeros(T, bool),
        meta=meta,
        frames=rng.integers(0, 256, size=(T + 1, 8, 10, 3), dtype=np.uint8) if frames else None,
    )


def write_raw(
    path: Path, traj: Trajectory, *, meta_patch: dict | None = None, **array_patch
) -> Path:
    """Write an .npz that bypasses Trajectory validation, to build bad files on purpose."""
    arrays = traj.arrays()
    arrays.update(array_patch)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    meta = json.loads(traj.meta.to_json())
    meta.update(meta_patch or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)
    return path


def assert_same(a: Trajectory, b: Trajectory) -> None:
    assert a.meta == b.meta
    for name, arr in a.arrays().items():
        other = b.arrays()[name]
        assert arr.dtype == other.dtype and arr.shape == other.shape, name
        np.testing.assert_array_equal(arr, other, err_msg=name)
    assert (a.frames is None) == (b.frames is None)


# --- format ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "domain,frames", [("robot-push", False), ("pacman", False), ("robot-remove-and-push", True)]
)
def test_round_trip(tmp_path, domain, frames):
    traj = make_traj(domain, frames=frames)
    path = save_trajectory(traj, tmp_path / domain / "ep_000.npz")
    back = load_trajectory(path, expected_domain=domain)
    assert_same(traj, back)
    assert back.meta.keys == traj.meta.keys and back.meta.reset_options == traj.meta.reset_options
    meta = json.loads(np.load(path)["meta"][()])
    assert meta["format_version"] == 1 and meta["serlfd_version"] and meta["created"]


def test_next_episode_path_and_load_demos_order(tmp_path):
    folder = tmp_path / "robot-push-simple"
    assert next_episode_path(folder).name == "ep_000.npz"
    for i in range(3):
        save_trajectory(make_traj(seed=i), next_episode_path(folder))
    (folder / ".ep_003.npz.junk.tmp").write_bytes(b"half")  # a crash leftover is ignored
    assert [p.name for p in episode_paths(folder)] == ["ep_000.npz", "ep_001.npz", "ep_002.npz"]
    assert next_episode_path(folder).name == "ep_003.npz"
    loaded = load_demos(folder)
    np.testing.assert_array_equal(loaded[1].x, make_traj(seed=1).x)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SerlfdError, match="no demonstrations"):
        load_demos(tmp_path / "empty")
    with pytest.raises(SerlfdError, match="already exists"):
        save_trajectory(make_traj(), folder / "ep_000.npz")


def test_validation_when_built():
    good = make_traj()
    fields = good.arrays() | {"meta": good.meta}

    def build(**patch):
        return Trajectory(**(fields | patch))

    with pytest.raises(SerlfdError, match="field 'p2'.*shape"):
        build(p2=good.p2[:, :3])
    with pytest.raises(SerlfdError, match="field 'a'.*dtype"):
        build(a=good.a.astype(np.float64))
    bad_p = good.p.copy()
    bad_p[2, 1] = 0.0
    with pytest.raises(SerlfdError, match="field 'p'.*not -1 or \\+1"):
        build(p=bad_p)
    early = good.terminated.copy()
    early[1] = True
    with pytest.raises(SerlfdError, match="field 'terminated'.*only the last step"):
        build(terminated=early)
    bad_x = good.x.copy()
    bad_x[3, 0] = np.inf
    with pytest.raises(SerlfdError, match="field 'x'.*non-finite"):
        build(x=bad_x, x2=np.concatenate([bad_x[1:], good.x2[-1:]]))
    with pytest.raises(SerlfdError, match="field 'x2'.*contiguous"):
        build(x2=good.x2[::-1].copy())
    with pytest.raises(SerlfdError, match="empty episode"):
        build(**{k: v[:0] for k, v in good.arrays().items()})
    with pytest.raises(SerlfdError, match="meta.predicate_names"):
        DemoMeta(**(good.meta.__dict__ | {"predicate_names": ("a", "b")}))


# --- bad files: the error names the file and the field -------------------------------------------


def bad_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, regex the one-line error must match)."""
    traj = make_traj("robot-push-simple")
    folder = tmp_path / "robot-push-simple"
    cases: dict[str, tuple[Path, str]] = {}
    p = write_raw(folder / "ep_000.npz", traj, p2=traj.p2[:, :4])
    cases["shape"] = (p, r"ep_000\.npz: field 'p2': shape \(6, 4\) != expected \(6, 6\)")
    p = write_raw(folder / "ep_001.npz", traj, meta_patch={"format_version": 2})
    cases["version"] = (p, r"ep_001\.npz: field 'meta.format_version': unknown format version 2")
    good = save_trajectory(traj, folder / "ep_002.npz")
    data = good.read_bytes()
    cut = folder / "ep_003.npz"
    cut.write_bytes(data[: len(data) // 2])
    cases["truncated"] = (cut, r"ep_003\.npz: not a readable \.npz file \(truncated or corrupt")
    r = traj.r.copy()
    r[2] = np.nan
    p = write_raw(folder / "ep_004.npz", traj, r=r)
    cases["nonfinite"] = (p, r"ep_004\.npz: field 'r': non-finite value nan at index \(2,\)")
    names = list(DOMAINS["robot-push-simple"].predicate_names)
    names[0], names[1] = names[1], names[0]
    p = write_raw(folder / "ep_005.npz", traj, meta_patch={"predicate_names": names})
    cases["predicate_names"] = (
        p,
        r"ep_005\.npz: field 'meta.predicate_names': .* do not match the robot-push-simple env's",
    )
    p = write_raw(folder / "ep_006.npz", traj, a=None)
    with zipfile.ZipFile(p) as zf:  # drop the 'a' member
        members = {n: zf.read(n) for n in zf.namelist() if n != "a.npy"}
    with zipfile.ZipFile(p, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    cases["missing"] = (p, r"ep_006\.npz: field 'a': missing array")
    return cases


def test_each_bad_file_has_a_clear_error(tmp_path):
    for name, (path, pattern) in bad_files(tmp_path).items():
        with pytest.raises(SerlfdError, match=pattern) as info:
            load_trajectory(path)
        assert info.value.path == str(path), name
    good = tmp_path / "robot-push-simple" / "ep_002.npz"
    with pytest.raises(
        SerlfdError,
        match=r"ep_002\.npz: field 'meta.domain': domain 'robot-push-simple' != expected 'robot-push'",
    ):
        load_trajectory(good, expected_domain="robot-push")
    # a folder named after another domain refuses episodes of this one
    other = tmp_path / "robot-push"
    other.mkdir()
    (other / "ep_000.npz").write_bytes(good.read_bytes())
    with pytest.raises(SerlfdError, match="meta.domain"):
        load_demos(other)


def test_bad_files_through_the_cli_exit_2_with_one_line(tmp_path, serlfd):
    cases = bad_files(tmp_path)
    for name in ("shape", "version", "truncated"):
        path, pattern = cases[name]
        proc = serlfd("check-demos", path, timeout=60)
        assert proc.returncode == 2, (name, proc.stdout, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (name, proc.stderr)
        assert re.search(pattern, lines[0]), (name, lines[0])
    good = tmp_path / "robot-push-simple" / "ep_002.npz"
    proc = serlfd("check-demos", good, timeout=60)
    assert proc.returncode == 0 and "1 episode of robot-push-simple" in proc.stdout, proc.stderr


# --- atomic writes --------------------------------------------------------------------------------


def test_failed_rename_leaves_no_partial_file(tmp_path, monkeypatch):
    folder = tmp_path / "robot-push-simple"
    older = save_trajectory(make_traj(seed=1), folder / "ep_000.npz")
    before = older.read_bytes()

    def boom(src, dst):
        raise KeyboardInterrupt  # Ctrl-C between the write and the rename

    monkeypatch.setattr(demos_mod.os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        save_trajectory(make_traj(seed=2), folder / "ep_001.npz")
    assert sorted(p.name for p in folder.iterdir()) == ["ep_000.npz"]  # no target, temp removed
    assert older.read_bytes() == before


def test_crash_between_write_and_rename_keeps_older_episodes(tmp_path):
    """A process killed after writing the temp file (before os.replace) leaves no ep_ file."""
    folder = tmp_path / "robot-push-simple"
    older = save_trajectory(make_traj(seed=1), folder / "ep_000.npz")
    before = older.read_bytes()
    script = f"""
import os, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_demos import make_traj
import serlfd_cli.demos.format as d
def crash(src, dst):
    assert os.path.getsize(src) > 0  # the temp file was fully written and fsynced
    os._exit(9)
d.os.replace = crash
d.save_trajectory(make_traj(seed=2), {str(folder / "ep_001.npz")!r})
"""
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 9, proc.stderr
    assert not (folder / "ep_001.npz").exists()
    assert older.read_bytes() == before
    assert [t.meta.seed for t in load_demos(folder)] == [7]  # the leftover temp file is ignored
    assert next_episode_path(folder).name == "ep_001.npz"


# --- the shipped demonstrations -------------------------------------------------------------------


def test_shipped_demo_counts():
    counts = {d: len(episode_paths(DEMOS_ROOT / d)) for d in SHIPPED_COUNTS}
    assert counts == SHIPPED_COUNTS
    size = sum(p.stat().st_size for d in SHIPPED_COUNTS for p in episode_paths(DEMOS_ROOT / d))
    assert size < 8 * 2**20, f"demos/ holds {size / 2**20:.1f} MB"


@pytest.mark.parametrize("domain", list(SHIPPED_COUNTS))
def test_shipped_demos_replay_to_success(domain):
    from serlfd_cli.demos.collector import action_keymap
    from serlfd_cli.demos.format import check_against_env
    from serlfd_cli.envs import make_env, split_observation

    trajs = load_demos(domain)
    keymap = action_keymap(domain)
    n = len(DOMAINS[domain].predicate_names)
    env = make_env(domain)
    try:
        for i, traj in enumerate(trajs):
            where = f"{domain} episode {i}"
            m = traj.meta
            assert m.success and m.collected_by == "scripted-keys" and m.domain == domain, where
            check_against_env(traj, env)
            if domain != "pacman":
                assert m.colour_layout == "blue_on_L1" and m.reset_options == {
                    "colour_layout": "blue_on_L1"
                }, where
            obs, info = env.reset(seed=m.seed, options=m.reset_options)
            x, p = split_observation(obs, n)
            np.testing.assert_allclose(x, traj.x[0], atol=1e-5, err_msg=where)
            np.testing.assert_array_equal(p, traj.p[0], err_msg=where)
            for t, key in enumerate(m.keys):
                np.testing.assert_array_equal(
                    np.asarray(keymap[key]), traj.a[t], err_msg=f"{where} step {t}"
                )
                obs, r, terminated, truncated, info = env.step(traj.a[t])
                x, p = split_observation(obs, n)
                np.testing.assert_array_equal(
                    p, traj.p2[t], err_msg=f"{where} step {t}: predicates"
                )
                np.testing.assert_array_equal(
                    info["predicates"], traj.p2[t], err_msg=f"{where} step {t}"
                )
                np.testing.assert_allclose(
                    x, traj.x2[t], atol=1e-4, err_msg=f"{where} step {t}: state"
                )
                assert r == pytest.approx(float(traj.r[t]), abs=1e-4), f"{where} step {t}"
                assert (terminated, truncated) == (
                    bool(traj.terminated[t]),
                    bool(traj.truncated[t]),
                ), where
            assert info["is_success"], where
            assert getattr(env.unwrapped, "colour_layout", None) == m.colour_layout, where
    finally:
        env.close()


def test_meta_file_is_plain_json_without_pickle(tmp_path):
    path = save_trajectory(make_traj(), tmp_path / "ep_000.npz")
    with np.load(path, allow_pickle=False) as data:
        assert set(data.files) == {
            "meta",
            "x",
            "p",
            "a",
            "r",
            "x2",
            "p2",
            "terminated",
            "truncated",
        }
        assert data["meta"].dtype.kind == "U"
    assert os.path.getsize(path) > 0
