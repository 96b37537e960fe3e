"""Demonstrations to and from Minari, the offline-RL dataset standard (``pip install -e '.[minari]'``).

``export_minari(demo_dir, out, name)`` writes one Minari dataset (HDF5, lossless: no JPEG) of a
demo folder, under ``out/<dataset id>/`` (``out`` is a Minari datasets root: load it with
``MINARI_DATASETS_PATH=out`` and ``minari.load_dataset(id)``). Per episode of ``T`` steps:

    observations  T+1 env observations: [x, p] vectors (robots), {"frames", "predicates"} (Pacman);
                  s_0 .. s_{T-1} from ``x``/``p``, s_T from ``x2[-1]``/``p2[-1]``
    actions       a (T, 4) float32 | (T,) int64;  rewards r;  terminations, truncations
    infos         "predicates" (T+1, N) float32 and "is_success" (T+1,) bool, as the env's info
                  dict gives them after reset and after each step; "frames" when the demo has them
    metadata      seed and options (the reset's), and ``serlfd_meta`` (the demo's JSON meta record)
                  and ``serlfd_file`` (its file name), so that an import gives the same files back

The dataset's env spec is our registered env's, so ``dataset.recover_environment()`` makes it
(its entry point imports ``serlfd_cli``, which registers the envs). The dataset is built in a
hidden folder beside its destination and renamed into place: an interrupted export leaves none.

``import_minari(dataset, out)`` writes a Minari dataset as demo files (format v1), for
``serlfd train --demos out``. A dataset that serlfd exported comes back exactly; any other one of
our envs' datasets is accepted with these stand-ins: ``collected_by: "minari"``, the key of each
unit action (``?`` for any other action), the episode's seed (else its index), ``colour_layout``
from the reset options (else ``blue_on_L1``), success from the ``is_success`` info (else: the
episode ends terminated).
"""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from serlfd_cli import __version__
from serlfd_cli.demos.format import (
    DemoMeta,
    Trajectory,
    check_against_env,
    check_episode_name,
    demo_folder,
    episode_paths,
    load_demos,
    save_trajectory,
)
from serlfd_cli.envs import DOMAINS, domain_name, domain_spec, env_id
from serlfd_cli.errors import SerlfdError, check_choice

FORMATS = ("minari",)
META_ATTR = "serlfd_meta"  # episode metadata: the demo's JSON meta record
FILE_ATTR = "serlfd_file"  # episode metadata: the demo's file name
INSTALL_HINT = "pip install -e '.[minari]'"


def _minari():
    try:
        import minari
    except ImportError:
        raise SerlfdError(f"minari is not installed ({INSTALL_HINT})", field="--to") from None
    return minari


def default_name(domain: str) -> str:
    return f"serlfd/{domain}/demos-v0"


def check_name(name: str) -> str:
    """A Minari dataset id: ``(namespace/)name-vN``."""
    from minari.dataset.minari_dataset import parse_dataset_id

    bad = (
        f"{name!r} is not a Minari dataset id: (namespace/)name-vN, e.g. serlfd/robot-push/demos-v0"
    )
    try:
        parse_dataset_id(name)
    except (ValueError, TypeError):
        raise SerlfdError(bad, field="--name") from None
    # The id becomes folders under the datasets root: no '.' or '..' part, no empty one.
    if any(part in ("", ".", "..") for part in name.split("/")) or "\\" in name:
        raise SerlfdError(bad + " (each part a plain name, no '.' or '..')", field="--name")
    return name


@contextlib.contextmanager
def datasets_root(root: Path) -> Iterator[None]:
    """Point Minari at ``root`` (it reads ``MINARI_DATASETS_PATH`` on every call) for a while."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def default_root() -> Path:
    """Minari's own datasets root: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""
    configured = os.environ.get("MINARI_DATASETS_PATH")
    return Path(configured) if configured else Path.home() / ".minari" / "datasets"


# --- export ----------------------------------------------------------------------------------
def episode_buffer(traj: Trajectory, index: int):
    """One demo as a Minari ``EpisodeBuffer`` (see the module docstring for the layout)."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    x_all = np.concatenate([traj.x, traj.x2[-1:]])
    p_all = np.concatenate([traj.p, traj.p2[-1:]]).astype(np.float32)
    if _flat(traj.domain):
        observations: Any = np.concatenate([x_all, p_all], axis=1).astype(np.float32)
    else:
        observations = {"frames": x_all, "predicates": p_all}
    success = np.zeros(len(traj) + 1, dtype=bool)
    success[-1] = traj.success
    infos: dict[str, np.ndarray] = {"predicates": p_all, "is_success": success}
    if traj.frames is not None:
        infos["frames"] = traj.frames
    options = traj.meta.reset_options or None
    return EpisodeBuffer(
        id=index,
        seed=traj.meta.seed,
        options=options,
        observations=observations,
        actions=traj.a,
        rewards=traj.r,
        terminations=traj.terminated,
        truncations=traj.truncated,
        infos=infos,
    )


@dataclass(frozen=True)
class Exported:
    dataset_id: str
    path: Path  # the dataset's folder: <root>/<dataset id>
    root: Path
    episodes: int
    steps: int


def export_minari(
    demo_dir: str | Path,
    out: str | Path | None = None,
    name: str | None = None,
    *,
    author: str | None = None,
    author_email: str | None = None,
) -> Exported:
    """Write the demos of ``demo_dir`` (a folder, or a domain name: its shipped demos) as one
    Minari dataset under the datasets root ``out``; returns where and how much."""
    minari = _minari()
    import gymnasium as gym

    folder, _ = demo_folder(demo_dir)
    trajs = load_demos(demo_dir)
    paths = episode_paths(folder)  # the files load_demos read, in the same order
    domain = trajs[0].domain
    dataset_id = check_name(name or default_name(domain))
    root = Path(out) if out is not None else default_root()
    final = root / dataset_id
    if final.exists():
        raise SerlfdError(
            "a Minari dataset is already there (give another --name or version)", path=final
        )
    root.mkdir(parents=True, exist_ok=True)
    collected = sorted({t.meta.collected_by for t in trajs})
    description = (
        f"serlfd demonstrations of {domain} ({env_id(domain)}): {len(trajs)} episodes, "
        f"{sum(len(t) for t in trajs)} steps, collected by {', '.join(collected)}. "
        f"Observations are the env's; infos hold the {len(domain_spec(domain).predicate_names)} predicate "
        f"values ({', '.join(domain_spec(domain).predicate_names)}) and is_success."
    )
    staging = Path(tempfile.mkdtemp(prefix=".serlfd-export-", dir=root))
    env = gym.make(env_id(domain))
    try:
        with datasets_root(staging), warnings.catch_warnings():
            # Minari warns for every metadata field left unset (a code permalink, an author...).
            warnings.filterwarnings("ignore", message=r".*is set to None", category=UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=[episode_buffer(t, i) for i, t in enumerate(trajs)],
                env=env,
                algorithm_name=", ".join(collected),
                author=author,
                author_email=author_email,
                description=description,
                data_format="hdf5",
                requirements=[f"serlfd=={__version__}"],
                jpeg_encoding=False,  # lossless: the round trip is exact
            )
            storage = dataset.storage
            storage.update_episode_metadata(
                [
                    {
                        META_ATTR: t.meta.to_json(),
                        FILE_ATTR: paths[i].name,
                    }
                    for i, t in enumerate(trajs)
                ]
            )
            storage.update_metadata(
                {
                    "serlfd_domain": domain,
                    "serlfd_predicate_names": list(domain_spec(domain).predicate_names),
                    "serlfd_version": __version__,
                }
            )
            episodes, steps = dataset.total_episodes, dataset.total_steps
        # Namespace folders (Minari keeps a small metadata file in each) are shared: add what is missing.
        for parent in reversed(Path(dataset_id).parents):  # serlfd, then serlfd/<domain>
            if str(parent) == ".":
                continue
            (root / parent).mkdir(exist_ok=True)
            for meta_file in (staging / parent).glob("*.json"):
                if not (root / parent / meta_file.name).exists():
                    shutil.copy2(meta_file, root / parent / meta_file.name)
        os.replace(staging / dataset_id, final)
    finally:
        env.close()
        shutil.rmtree(staging, ignore_errors=True)
    return Exported(dataset_id, final, root, episodes, steps)


# --- import ----------------------------------------------------------------------------------
def open_dataset(dataset: str, root: str | Path | None = None):
    """A Minari dataset by id (under ``root``, default Minari's) or by its folder."""
    minari = _minari()
    folder = Path(dataset)
    if folder.is_dir():
        data = folder / "data" if (folder / "data").is_dir() else folder
        try:
            return minari.MinariDataset(data)
        except (ValueError, OSError, KeyError) as exc:
            raise SerlfdError(f"not a Minari dataset ({exc})", path=folder) from None
    check_name(dataset)
    with datasets_root(Path(root) if root is not None else default_root()):
        try:
            return minari.load_dataset(dataset)
        except FileNotFoundError:
            raise SerlfdError(
                f"no Minari dataset {dataset!r} in {Path(root) if root else default_root()}",
                field="DATASET",
            ) from None


def _dataset_domain(dataset, domain: str | None) -> str:
    spec_id = getattr(dataset.env_spec, "id", None)
    ours = spec_id if spec_id in {s.env_id for s in DOMAINS.values()} else None
    if domain is not None:
        wanted = domain_name(domain)
        if ours is not None and domain_name(ours) != wanted:
            raise SerlfdError(
                f"the dataset was recorded in {ours}, not {env_id(wanted)}", field="--domain"
            )
        return wanted
    if ours is None:
        raise SerlfdError(
            f"the dataset's env {spec_id!r} is not a serlfd env; give --domain "
            f"({', '.join(DOMAINS)}) if its observations and actions are one of ours",
            field="--domain",
        )
    return domain_name(ours)


def _keys(domain: str, actions: np.ndarray) -> tuple[str, ...]:
    """The keyboard key of each action where one key gives it exactly, else ``?``."""
    keymap = domain_spec(domain).load("keymap") or {}
    return tuple(next((k for k, v in keymap.items() if np.array_equal(a, v)), "?") for a in actions)


def _flat(domain: str) -> bool:
    """The env's observation is one vector [x, p] (else a dict of frames and predicates)."""
    return domain_spec(domain).state_shape is None


def _split(domain: str, observations: Any) -> tuple[np.ndarray, np.ndarray]:
    """(x, p) for the T+1 states of an episode's observations."""
    n = len(domain_spec(domain).predicate_names)
    if _flat(domain):
        obs = np.asarray(observations)
        if obs.ndim != 2 or obs.shape[1] <= n:
            raise SerlfdError(
                f"observations of shape {obs.shape}: expected (T+1, D + {n})", field="observations"
            )
        return obs[:, :-n].astype(np.float32), obs[:, -n:].astype(np.float32)
    if not isinstance(observations, dict) or set(observations) != {"frames", "predicates"}:
        raise SerlfdError(
            f"{domain} observations must be a dict of frames and predicates", field="observations"
        )
    return (
        np.asarray(observations["frames"], dtype=np.uint8),
        np.asarray(observations["predicates"], dtype=np.float32),
    )


def _plain(value: Any) -> Any:
    """h5py attribute values (numpy scalars, bytes) as JSON-able Python values."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, bytes):
        return value.decode()
    if hasattr(value, "item"):
        return value.item()
    return value


def episode_trajectory(domain: str, episode, metadata: dict[str, Any], env_version: int):
    """One Minari episode as a Trajectory (its meta record restored when serlfd wrote it)."""
    x_all, p_all = _split(domain, episode.observations)
    T = len(episode.rewards)
    if len(x_all) != T + 1:
        raise SerlfdError(
            f"{len(x_all)} observations for {T} steps (Minari keeps T+1)", field="observations"
        )
    a = np.asarray(episode.actions)
    a = a.astype(np.int64) if domain_spec(domain).discrete else a.astype(np.float32)
    infos = episode.infos or {}
    frames = infos.get("frames")
    if META_ATTR in metadata:
        meta = DemoMeta.from_json(str(_plain(metadata[META_ATTR])))
    else:
        options = _plain(metadata.get("options")) or None
        terminated = bool(np.asarray(episode.terminations)[-1])
        success = bool(np.asarray(infos["is_success"])[-1]) if "is_success" in infos else terminated
        seed = metadata.get("seed")
        spec = domain_spec(domain)
        meta = DemoMeta(
            domain=domain,
            env_id=env_id(domain),
            env_version=env_version,
            predicate_names=spec.predicate_names,
            colour_layout=(options or {}).get("colour_layout", spec.colour_layouts[0])
            if spec.colour_layouts
            else None,
            seed=int(seed) if seed is not None else int(episode.id),
            reset_options=options,
            collected_by="minari",
            keys=_keys(domain, a),
            success=success and terminated,
        )
    return Trajectory(
        x=x_all[:-1],
        p=p_all[:-1],
        a=a,
        r=np.asarray(episode.rewards, dtype=np.float32),
        x2=x_all[1:],
        p2=p_all[1:],
        terminated=np.asarray(episode.terminations, dtype=bool),
        truncated=np.asarray(episode.truncations, dtype=bool),
        meta=meta,
        frames=None if frames is None else np.asarray(frames, dtype=np.uint8),
    )


@dataclass(frozen=True)
class Imported:
    dataset_id: str
    domain: str
    paths: list[Path]
    steps: int
    exact: int  # episodes whose serlfd meta record came back (exported by serlfd)


def import_minari(
    dataset: str,
    out: str | Path,
    *,
    root: str | Path | None = None,
    domain: str | None = None,
) -> Imported:
    """Write every episode of a Minari dataset as ``out/ep_NNN.npz`` (demo format v1).

    All episodes are converted and checked before the first file is written."""
    import gymnasium as gym

    from serlfd_cli.envs import make_env

    data = open_dataset(dataset, root)
    name = data.spec.dataset_id
    dom = _dataset_domain(data, domain)
    out = Path(out)
    if out.is_dir() and episode_paths(out):
        raise SerlfdError("already holds demonstrations; import into an empty folder", path=out)
    creator = gym.envs.registration.load_env_creator(gym.spec(env_id(dom)).entry_point)
    env_version = int(creator.ENV_VERSION)
    indices = list(data.episode_indices)
    metadatas = list(data.storage.get_episode_metadata(indices))
    trajs, names = [], []
    for episode, metadata in zip(data.iterate_episodes(indices), metadatas, strict=True):
        where = f"{name} episode {episode.id}"
        try:
            traj = episode_trajectory(dom, episode, metadata, env_version)
        except SerlfdError as err:
            raise SerlfdError(err.message, path=where, field=err.field) from None
        trajs.append(traj)
        # The file name comes from the dataset, which anyone may have written: a plain episode
        # file name (ep_NNN.npz) or nothing, never a path out of --out.
        file_name = str(_plain(metadata.get(FILE_ATTR, ""))) or None
        if file_name is not None:
            check_episode_name(file_name, path=where, field=FILE_ATTR)
        names.append(file_name)
    if not trajs:
        raise SerlfdError("the dataset has no episodes", field="DATASET")
    env = make_env(dom)
    try:
        shape = tuple(env.observation_space.shape or ())
        if _flat(dom) and shape != (trajs[0].x.shape[1] + trajs[0].p.shape[1],):
            raise SerlfdError(
                f"observations of {trajs[0].x.shape[1] + trajs[0].p.shape[1]} values; "
                f"{env_id(dom)} has {shape[0]}",
                path=name,
                field="observations",
            )
        for traj in trajs:
            check_against_env(traj, env, path=name)
    finally:
        env.close()
    # File names: the exported ones when they are all there and distinct, else ep_000, ep_001...
    if any(n is None for n in names) or len(set(names)) != len(names):
        names = [f"ep_{i:03d}.npz" for i in range(len(trajs))]
    written = [save_trajectory(t, out / n) for t, n in zip(trajs, names, strict=True)]
    # (every name is checked above; a link planted in the folder meanwhile is replaced, never
    # written through: save_trajectory renames a new file into place)
    exact = sum(META_ATTR in m for m in metadatas)
    return Imported(name, dom, written, sum(len(t) for t in trajs), exact)


def describe_export(result: Exported) -> str:
    code = (
        f'import minari; d = minari.load_dataset("{result.dataset_id}"); '
        "env = d.recover_environment()"
    )
    return (
        f"wrote Minari dataset {result.dataset_id}: {result.episodes} episodes, {result.steps} steps "
        f"-> {result.path}\nload it: MINARI_DATASETS_PATH={shlex.quote(str(result.root))} "
        f"python -c {shlex.quote(code)}"
    )


def describe_import(result: Imported, out: Path) -> str:
    how = (
        "exactly as exported"
        if result.exact == len(result.paths)
        else f"{result.exact} with their serlfd records"
    )
    return (
        f"imported {result.dataset_id}: {len(result.paths)} episodes, {result.steps} steps of "
        f"{result.domain} ({how}) -> {out}\ntrain on them: serlfd train --domain {result.domain} "
        f"--demos {shlex.quote(str(out))}"
    )


# --- the commands ----------------------------------------------------------------------------
def export_demos_command(
    demo_dir: Annotated[
        str,
        typer.Argument(
            help="Folder of ep_NNN.npz demonstrations, or a domain name (its shipped demos)."
        ),
    ],
    to: Annotated[str, typer.Option("--to", help="Target format: minari.")] = "minari",
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Minari datasets root: the dataset goes to OUT/<name>/ (load it with "
            "MINARI_DATASETS_PATH=OUT). Default: $MINARI_DATASETS_PATH, else ~/.minari/datasets.",
        ),
    ] = None,
    name: Annotated[
        str | None,
        typer.Option(help="Dataset id, (namespace/)name-vN (default: serlfd/<domain>/demos-v0)."),
    ] = None,
    author: Annotated[str | None, typer.Option(help="Author recorded in the dataset.")] = None,
    author_email: Annotated[
        str | None, typer.Option(help="Author's contact recorded in the dataset.")
    ] = None,
) -> None:
    """Export demonstrations as a Minari dataset: observations, actions, rewards, terminations,
    truncations, the predicates in the infos and our env's spec (recover_environment works)."""
    check_choice(to, FORMATS, "format", field="--to", verb="use")
    result = export_minari(demo_dir, out, name, author=author, author_email=author_email)
    typer.echo(describe_export(result))


def import_demos_command(
    dataset: Annotated[
        str,
        typer.Argument(help="Minari dataset id (e.g. serlfd/robot-push/demos-v0) or its folder."),
    ],
    out: Annotated[
        Path,
        typer.Option("--out", help="Empty folder to write ep_NNN.npz into (demo format v1)."),
    ],
    source: Annotated[str, typer.Option("--from", help="Source format: minari.")] = "minari",
    root: Annotated[
        Path | None,
        typer.Option(
            "--root",
            help="Minari datasets root to find DATASET in (default: $MINARI_DATASETS_PATH, "
            "else ~/.minari/datasets).",
        ),
    ] = None,
    domain: Annotated[
        str | None,
        typer.Option(help="The domain, when the dataset's env spec is not one of ours."),
    ] = None,
) -> None:
    """Import a Minari dataset as demonstrations, to train on it: serlfd train --demos OUT."""
    check_choice(source, FORMATS, "format", field="--from", verb="use")
    result = import_minari(dataset, out, root=root, domain=domain)
    typer.echo(describe_import(result, out))
