"""A real ``mlflow server`` that fails: tracking never hangs a run, and loses nothing (issue 15).

Every test starts its own ``mlflow server`` on 127.0.0.1 (a free port, a SQLite backend and an
artifact folder in the test's tmp folder), kills it with SIGKILL (its whole process group, which
only it is in) and restarts it on the same port and store, as an operator restarting a shared
server would. Training runs are the real CLI in subprocesses at the smoke profile; nothing under
test is mocked. Each test prints what it measured (``-s`` shows it): the time from the fault to
the first message, and what was lost (nothing).

1. An unreachable URI at start (nothing listening, or a socket that never answers): ``train``,
   ``ablate``, ``runs`` and ``plot`` stop with one line naming the URI within 15 s, exit 2, and
   write nothing.
2. The server killed mid-run and restarted 30 s later: one warning line, training and
   checkpoints go on, the run finishes, and its history has every episode once.
3. The server down to the end: the run finishes, one line names what is unsent and
   ``serlfd sync``; after a restart ``serlfd sync`` sends it all, once.
4. SIGKILL of the run while the server is down (the spool holds unsent episodes), then
   ``--resume``: every step once, and the history equals an uninterrupted run with the same seed.
5. ``serlfd ablate --executor ray`` with its driver SIGKILLed mid-grid: the grid resumes and
   every cell has one run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient
from terminal_session import CLI  # the real `serlfd`, as conftest runs it

from serlfd_cli.tracking import KIND_TAG, RUN_DIR_TAG, SEED_TAG, VARIANT_TAG
from serlfd_cli.tracking.spool import SPOOL_NAME, Spool

DOMAIN, AGENT = "robot-push-simple", "td3"
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MLFLOW_TRACKING_URI": ""}
for _name in ("MLFLOW_HTTP_REQUEST_TIMEOUT", "MLFLOW_HTTP_REQUEST_MAX_RETRIES"):
    ENV.pop(_name, None)  # the defaults serlfd sets are what is tested


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """One ``mlflow server`` process on 127.0.0.1:port over ``root`` (SQLite + artifacts), in
    its own process group so that SIGKILL reaches its workers and nothing else."""

    def __init__(self, root: Path):
        self.root, self.port = root, free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log = root / f"server-{self.port}.log"
        self.started_in: float | None = None

    def launch(self) -> ServerProcess:
        args = [
            str(Path(sys.executable).with_name("mlflow")),
            "server",
            "--backend-store-uri",
            f"sqlite:///{self.root / 'mlflow.db'}",
            "--artifacts-destination",
            str(self.root / "artifacts"),
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--workers",
            "1",
        ]
        env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
        # No job runner (GenAI scorers): it is a dozen more processes, and tracking needs none.
        env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"
        self._t0 = time.monotonic()
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(
                args, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
            )
        return self

    def ready(self, timeout: float = 1200.0) -> ServerProcess:
        import urllib.request

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mlflow server exited: {self.log.read_text()[-2000:]}")
            with contextlib.suppress(OSError):
                with urllib.request.urlopen(f"{self.url}/health", timeout=2) as r:
                    if r.status == 200:
                        self.started_in = self.started_in or time.monotonic() - self._t0
                        return self
            time.sleep(0.5)
        self.kill()
        raise RuntimeError(f"mlflow server did not start in {timeout} s")

    def kill(self) -> None:
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.proc = None


class Front:
    """The address the runs use, 127.0.0.1:port: while the service is up it takes connections
    and relays them to the current server process; ``down()`` closes it and resets every open
    connection, as the death of a server at that address does (connections are refused)."""

    def __init__(self):
        import threading

        self.port = free_port()
        self._listener: socket.socket | None = None
        self._backend: int | None = None
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()

    def up(self, backend: int) -> None:
        import threading

        with self._lock:
            self._backend = backend
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(("127.0.0.1", self.port))
            sock.listen(64)
            self._listener = sock
        threading.Thread(target=self._accept, args=(sock,), daemon=True).start()

    def down(self) -> None:
        with self._lock:
            sock, self._listener = self._listener, None
            conns, self._conns = self._conns, set()
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.setsockopt(
                    socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00"
                )
                conn.close()

    def _accept(self, sock: socket.socket) -> None:
        import threading

        while True:
            try:
                client, _ = sock.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(("127.0.0.1", self._backend), timeout=10)
                upstream.settimeout(None)
            except OSError:
                client.close()
                continue
            with self._lock:
                if self._listener is not sock:
                    client.close()
                    upstream.close()
                    return
                self._conns |= {client, upstream}
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := src.recv(65536):
                dst.sendall(data)
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)


class Server:
    """A tracking service at one address (``uri``) over one store, as an operator runs it:
    ``kill()`` SIGKILLs the ``mlflow server`` process (the address then refuses connections),
    ``start()`` brings a server process up at the same address over the same store.

    Starting ``mlflow server`` takes seconds on an idle machine and many minutes on a busy one,
    so the next process is launched ahead (a spare, idle, on a port of its own) and ``start()``
    puts it behind the address: the runs see the same address refuse and then answer again
    after the outage the test chooses, whatever the machine's speed."""

    def __init__(self, root: Path):
        root.mkdir(parents=True, exist_ok=True)
        self.root = root
        self.front = Front()
        self.uri = f"http://127.0.0.1:{self.front.port}"
        self.current: ServerProcess | None = None
        self.spare = ServerProcess(root).launch()

    def start(self) -> Server:
        if self.current is None:
            self.current = self.spare.ready()
            self.spare = ServerProcess(self.root).launch()
            self.front.up(self.current.port)
        return self

    def kill(self) -> None:
        if self.current is not None:
            self.current.kill()
            self.current = None
        self.front.down()

    def close(self) -> None:
        self.kill()
        self.spare.kill()

    @property
    def proc(self):
        return None if self.current is None else self.current.proc

    def client(self) -> MlflowClient:
        return MlflowClient(self.uri)


@pytest.fixture(scope="module")
def _module_server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("server"))
    yield srv
    srv.close()


@pytest.fixture
def server(_module_server):
    """The module's tracking service (one store; each test uses seeds of its own), up at the
    test's start; the tests kill and restart it themselves."""
    return _module_server.start()


@pytest.fixture(autouse=True)
def _one_thread():
    # what the CLI sets for its run (grid/runner.py), so that an in-process reference computes the
    # CLI's bits: without flushing, a smoke run's critic loss first differs at episode 333
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    yield
    torch.set_flush_denormal(False)


def train_args(results: Path, episodes: int, seed: int = 5, variant: str = "se") -> list[str]:
    sets = [
        f"train.episodes={episodes}",
        "tracking.checkpoint_every=1",
        "tracking.log_every=1",
        "tracking.rerun_every=0",
    ]
    args = CLI + [
        "train",
        "--domain",
        DOMAIN,
        "--agent",
        AGENT,
        "--variant",
        variant,
        "--seed",
        str(seed),
        "--profile",
        "smoke",
        "--threads",
        "1",
        "--results",
        str(results),
    ]
    for override in sets:
        args += ["--set", override]
    return args


class Reader:
    """Reads a child's stderr on a thread, with the time each line arrived."""

    def __init__(self, stream):
        import threading

        self.lines: list[tuple[float, str]] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for raw in iter(stream.readline, b""):
            self.lines.append((time.monotonic(), raw.decode(errors="replace").rstrip("\n")))

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def first(self, needle: str) -> float | None:
        return next((t for t, line in self.lines if needle in line), None)

    def count(self, needle: str) -> int:
        return sum(needle in line for _, line in self.lines)

    def join(self) -> None:
        self._thread.join(timeout=10)


def launch(args: list[str], env: dict) -> tuple[subprocess.Popen, Reader]:
    proc = subprocess.Popen(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, start_new_session=True
    )
    return proc, Reader(proc.stderr)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def the_run(client: MlflowClient, seed: int | None = None):
    """The one seed run (of ``seed``) in the store, or None."""
    exp = client.get_experiment_by_name(f"{DOMAIN}/{AGENT}")
    if exp is None:
        return None
    runs = [
        r
        for r in client.search_runs([exp.experiment_id])
        if r.data.tags.get(KIND_TAG) == "seed"
        and (seed is None or r.data.tags.get(SEED_TAG) == str(seed))
    ]
    return runs[0] if len(runs) == 1 else None


def steps(client: MlflowClient, run_id: str, key: str = "score") -> list[int]:
    return sorted(m.step for m in client.get_metric_history(run_id, key))


def history(client: MlflowClient, run_id: str, key: str) -> list[tuple[int, float]]:
    return sorted((m.step, m.value) for m in client.get_metric_history(run_id, key))


def wait_for(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None, every=0.5):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process ended (rc {proc.returncode}) before {what}")
        time.sleep(every)
    raise AssertionError(f"timed out waiting for {what}")


def logged(server: Server, at_least: int, seed: int | None = None):
    """The one run (of ``seed``) once it has ``at_least`` score steps in the store."""

    def check():
        with contextlib.suppress(Exception):
            client = server.client()
            run = the_run(client, seed)
            if run is not None and len(steps(client, run.info.run_id)) >= at_least:
                return run
        return None

    return check


_PACE: list[float] = []  # seconds per smoke episode on this machine, once measured


def episode_seconds(client: MlflowClient, run_id: str) -> float:
    """Seconds per episode from the metric timestamps of the episodes logged so far."""
    stamps = sorted((m.step, m.timestamp) for m in client.get_metric_history(run_id, "score"))
    assert len(stamps) >= 2, "a pace needs two episodes"
    # Each stamp is an episode's end, so from the first stamp on there is no start-up.
    (s0, t0), (s1, t1) = stamps[0], stamps[-1]
    return max(0.01, (t1 - t0) / 1000 / max(1, s1 - s0))


def launch_outlasting(
    server: Server, results: Path, outlast_s: float, seeds: tuple[int, ...], first: int
):
    """A training run that is still going ``outlast_s`` seconds after its ``first``-th episode is
    in the store, on a slow machine or a fast one: the number of episodes comes from the
    measured pace (a first, short run measures it when it is not known yet, and is killed once
    it has). Each try takes the next of ``seeds`` (one run per seed in the store). Returns
    (process, stderr reader, episodes, the run once ``first`` episodes are in)."""
    server.spare.ready()  # the restart to come is then immediate, however slow the machine
    env = {**ENV, "MLFLOW_TRACKING_URI": server.uri}
    for seed in seeds:
        if _PACE:
            episodes = int(outlast_s * 1.5 / _PACE[-1]) + first + 4
        else:
            episodes = first + 8
        proc, err = launch(train_args(results, episodes, seed=seed), env)
        run = wait_for(logged(server, first, seed), 900, f"{first} episodes", proc)
        pace = episode_seconds(server.client(), run.info.run_id)
        _PACE.append(pace)
        if (episodes - first) * pace >= outlast_s * 1.2:
            return proc, err, episodes, run
        stop(proc)  # too fast for this length: its pace is known, a longer one follows
    raise AssertionError(f"could not size a run to outlast {outlast_s} s (pace {_PACE})")


def checkpoint_episode(run_dir: Path) -> int:
    """The episode of the newest checkpoint (run.json's neighbour), from its mtime-ordered copy."""
    from serlfd_cli.grid.checkpoints import load_checkpoint

    state, _ = load_checkpoint(run_dir)
    return int(state["episode"])


def run_logs(results: Path) -> str:
    """The tails of a grid's run logs (each worker's output, tracebacks included), for a message."""
    return "".join(
        f"\n--- {log.name}\n" + log.read_text(errors="replace")[-3000:]
        for log in sorted(results.rglob("*.log"))
    )


def report(what: str, **numbers) -> None:
    print(f"\n[measured] {what}: " + ", ".join(f"{k}={v}" for k, v in numbers.items()))


# --------------------------------------------------------------------------------------------
# 0. The spool itself (no server, no training: fast)
# --------------------------------------------------------------------------------------------


def test_spool_is_append_only_ordered_and_survives_a_torn_tail(tmp_path):
    from serlfd_cli.errors import SerlfdError

    spool = Spool(tmp_path, uri="http://x", run_id="r1")
    first = spool.append([{"op": "metrics", "run": "r1", "m": [["score", 1.5, 10, 1]]}])
    spool.append(
        [
            {"op": "metrics", "run": "r1", "m": [["score", float("nan"), 11, 2]]},
            {"op": "tags", "run": "r1", "t": [["a", "b"]]},
        ]
    )
    assert [r["seq"] for r in spool.unsent()] == [1, 2, 3]
    with pytest.raises(SerlfdError, match="in use by another process"):
        Spool(tmp_path)  # one owner at a time
    spool.ack(first[0]["seq"])
    assert [r["seq"] for r in spool.unsent()] == [2, 3]
    spool.close()
    with (tmp_path / SPOOL_NAME).open("a") as fh:
        fh.write('{"seq": 4, "op": "metr')  # a kill mid-write
    again = Spool(tmp_path)
    unsent = again.unsent()
    assert [r["seq"] for r in unsent] == [2, 3] and again.uri == "http://x"
    assert str(unsent[0]["m"][0][1]) == "nan" and again.max_step("score") == 2
    assert (tmp_path / SPOOL_NAME).read_bytes().endswith(b"\n"), "the torn tail is cut off"
    (rec,) = again.append([{"op": "terminate", "run": "r1", "status": "FINISHED", "end": 12}])
    assert rec["seq"] == 4
    again.ack(4)  # all sent: emptied, numbering goes on
    assert again.unsent() == [] and (tmp_path / SPOOL_NAME).read_bytes() == b""
    again.close()
    third = Spool(tmp_path)
    assert third.append([{"op": "tags", "run": "r1", "t": []}])[0]["seq"] == 5
    third.close()


def test_reason_names_the_cause_in_a_few_words():
    import requests
    from mlflow.exceptions import MlflowException

    from serlfd_cli.tracking.mlflow import reason

    try:
        try:
            requests.get(f"http://127.0.0.1:{free_port()}/", timeout=2)
        except requests.RequestException as exc:
            raise MlflowException(f"API request failed with exception {exc}") from None
    except MlflowException as wrapped:
        assert reason(wrapped) == "connection refused"


# --------------------------------------------------------------------------------------------
# 2-4. The server dies under a running training
# --------------------------------------------------------------------------------------------


def test_server_killed_mid_run_and_restarted_30s_later(tmp_path, server):
    results = tmp_path / "results"
    # Long enough for the outage (30 s), the writer's next try after the restart (it tries at
    # 2, 6, 14, 29 and 44 s of an outage) and a few more episodes.
    proc, err, episodes, run = launch_outlasting(server, results, 60, seeds=(5, 6, 7), first=3)
    try:
        run_dir = Path(run.data.tags[RUN_DIR_TAG])
        at_kill = checkpoint_episode(run_dir)
        killed_at = time.monotonic()
        server.kill()
        warned = wait_for(
            lambda: err.first("does not answer"), 120, "the warning line", proc, every=0.1
        )
        time.sleep(max(0.0, 30 - (time.monotonic() - killed_at)))
        during = checkpoint_episode(run_dir)
        assert proc.poll() is None, "the run must outlast the outage"
        server.start()
        restarted_at = time.monotonic()
        proc.wait(timeout=1800)
        err.join()
    finally:
        stop(proc)
    assert proc.returncode == 0, err.text()[-3000:]
    assert "Traceback" not in err.text()
    assert err.count("does not answer") == 1, err.text()  # one line, not one per episode
    assert err.count("answers again after") == 1, err.text()
    assert err.count("could not be sent") == 0, err.text()
    assert during >= at_kill + 1, "training and checkpointing went on while the server was down"
    client = server.client()
    run = client.get_run(run.info.run_id)
    assert run.info.status == "FINISHED"
    for key in ("score", "critic_loss", "se_loss", "success_rate_100"):
        assert steps(client, run.info.run_id, key) == list(range(1, episodes + 1)), key
    assert {"recipe.yaml", "checkpoints"} <= {
        a.path for a in client.list_artifacts(run.info.run_id)
    }
    assert run.data.params["train.episodes"] == str(episodes)
    assert Spool(run_dir).unsent() == []
    report(
        "server killed mid-run, restarted 30 s later",
        first_message_s=f"{warned - killed_at:.1f}",
        checkpoint_at_kill=at_kill,
        checkpoint_30s_later=during,
        finished_s_after_restart=f"{time.monotonic() - restarted_at:.0f}",
        lost="nothing",
    )


def test_server_down_to_the_end_then_sync(tmp_path, server):
    results = tmp_path / "results"
    episodes = 8
    server.spare.ready()
    proc, err = launch(
        train_args(results, episodes, seed=41), {**ENV, "MLFLOW_TRACKING_URI": server.uri}
    )
    try:
        run = wait_for(logged(server, 1, 41), 900, "1 episode in the store", proc)
        run_id, run_dir = run.info.run_id, Path(run.data.tags[RUN_DIR_TAG])
        killed_at = time.monotonic()
        server.kill()
        proc.wait(timeout=1800)
        ended_at = time.monotonic()
        err.join()
    finally:
        stop(proc)
    text = err.text()
    assert proc.returncode == 0, text[-3000:]
    assert "Traceback" not in text
    assert err.count("does not answer") == 1, text
    (unsent,) = [line for _, line in err.lines if "could not be sent" in line]
    assert f"serlfd sync {run_dir}" in unsent and SPOOL_NAME in unsent, unsent
    warned = err.first("does not answer")
    left = Spool(run_dir)
    pending = left.unsent()
    left.close()
    assert pending and pending[-1]["op"] == "terminate", "the end of the run is spooled too"

    server.start()
    t0 = time.monotonic()
    synced = subprocess.run(
        CLI + ["sync", str(run_dir), "--results", str(results)],
        capture_output=True,
        text=True,
        timeout=900,
        env=ENV,  # no URI given: the spool knows where the run lives
    )
    assert synced.returncode == 0, synced.stderr
    assert "sent" in one_line(synced.stderr) and server.uri in synced.stderr
    client = server.client()
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    for key in ("score", "critic_loss", "se_loss"):
        assert steps(client, run_id, key) == list(range(1, episodes + 1)), key
    names = {a.path for a in client.list_artifacts(run_id)}
    assert {"recipe.yaml", "checkpoints"} <= names, names  # the weights: logged while down
    again = subprocess.run(
        CLI + ["sync", run_id, "--tracking-uri", server.uri, "--results", str(results)],
        capture_output=True,
        text=True,
        timeout=900,
        env=ENV,
    )
    assert again.returncode == 0 and "nothing to send" in again.stderr, again.stderr
    assert steps(client, run_id) == list(range(1, episodes + 1)), "a second sync adds nothing"
    report(
        "server down to the end, then serlfd sync",
        first_message_s=f"{warned - killed_at:.1f}",
        run_ended_s_after_kill=f"{ended_at - killed_at:.0f}",
        unsent_records=len(pending),
        sync_s=f"{time.monotonic() - t0:.1f}",
        lost="nothing",
    )


def test_sigkill_while_server_down_then_resume_equals_uninterrupted(tmp_path, server):
    from serlfd_cli.grid.train import train
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.tracking.mlflow import MlflowTracker
    from serlfd_cli.variants import get_variant

    results = tmp_path / "results"
    # outlasting: time to see 3 episodes go to the spool before the kill
    proc, err, episodes, run = launch_outlasting(server, results, 20, seeds=(21, 22, 23), first=2)
    seed = int(run.data.tags[SEED_TAG])
    try:
        run_id, run_dir = run.info.run_id, Path(run.data.tags[RUN_DIR_TAG])
        killed_at = time.monotonic()
        server.kill()

        def spooled_ahead():
            # unsent episodes in the spool, and a checkpoint past the last one the store has
            with contextlib.suppress(Exception):
                records = [json.loads(x) for x in (run_dir / SPOOL_NAME).read_text().splitlines()]
                sent = json.loads((run_dir / "tracking.sent").read_text())["seq"]
                unsent = {
                    m[3]
                    for r in records
                    if r["seq"] > sent and r["op"] == "metrics"
                    for m in r["m"]
                }
                if len(unsent) >= 3:
                    return sorted(unsent)
            return None

        def warned_and_spooled():
            # both, in either order: a fast machine spools 3 episodes before the first retry
            return spooled_ahead() if err.first("does not answer") is not None else None

        unsent_steps = wait_for(
            warned_and_spooled, 900, "the warning and 3 unsent episodes in the spool", proc
        )
        warned = err.first("does not answer")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        err.join()
    finally:
        stop(proc)
    assert warned is not None, err.text()
    at_kill = checkpoint_episode(run_dir)
    server.start()
    resumed = subprocess.run(
        CLI + ["train", "--resume", str(run_dir), "--results", str(results), "--threads", "1"],
        capture_output=True,
        text=True,
        timeout=1800,
        env={**ENV, "MLFLOW_TRACKING_URI": server.uri},
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "Traceback" not in resumed.stderr
    client = server.client()
    assert client.get_run(run_id).info.status == "FINISHED"
    assert steps(client, run_id) == list(range(1, episodes + 1)), "no gaps, no duplicate steps"

    recipe = load_recipe(
        recipe_path(DOMAIN, AGENT),
        profile="smoke",
        overrides=[
            f"train.episodes={episodes}",
            "tracking.checkpoint_every=1",
            "tracking.log_every=1",
            "tracking.rerun_every=0",
        ],
    )
    reference = MlflowTracker(results=tmp_path / "reference")
    train(
        recipe,
        get_variant("se"),
        seed=seed,
        run_dir=tmp_path / "reference" / "run",
        profile="smoke",
        tracker=reference,
    )
    ref = MlflowClient(reference.tracking_uri)
    (ref_run,) = ref.search_runs([ref.get_experiment_by_name(f"{DOMAIN}/{AGENT}").experiment_id])
    # The whole history equals the uninterrupted run: every spooled episode reached the store once
    # and unchanged, and the resumed run went on from its checkpoint exactly (the checkpoint holds
    # the pybullet world, contact manifolds included: test_resume.py).
    for key in ("score", "critic_loss", "se_loss", "score_100"):
        assert history(client, run_id, key) == history(ref, ref_run.info.run_id, key), key
    report(
        "SIGKILL while the server is down, then --resume",
        first_message_s=f"{warned - killed_at:.1f}",
        unsent_episodes_at_kill=unsent_steps,
        checkpoint_at_kill=at_kill,
        lost="nothing (history equals the uninterrupted run)",
    )


# --------------------------------------------------------------------------------------------
# Grids: a driver killed by SIGKILL (Ray), and interrupts (both executors)
# --------------------------------------------------------------------------------------------


def grid_args(results: Path, executor: str, episodes: int, seeds: str = "1,2") -> list[str]:
    args = CLI + [
        "ablate",
        "--domain",
        DOMAIN,
        "--agent",
        AGENT,
        "--variants",
        "rlfd",
        "--seeds",
        seeds,
        "--profile",
        "smoke",
        "--workers",
        "2",
        "--executor",
        executor,
        "--results",
        str(results),
    ]
    for override in (
        f"train.episodes={episodes}",
        "tracking.checkpoint_every=1",
        "tracking.log_every=1",
        "tracking.rerun_every=0",
    ):
        args += ["--set", override]
    return args


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc): only processes this test started."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in out:
                out.add(child)
                todo.append(child)
    return out


def command_line(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return ""


def alive(pids: set[int]) -> set[int]:
    left = set()
    for pid in pids:
        with contextlib.suppress(OSError):
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            if state != "Z":
                left.add(pid)
    return left


def kill_all(pids: set[int]) -> None:
    for pid in alive(pids):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def seed_runs(client: MlflowClient) -> list:
    """The grid's runs (variant rlfd: the single-run tests train se)."""
    exp = client.get_experiment_by_name(f"{DOMAIN}/{AGENT}")
    if exp is None:
        return []
    return [
        r
        for r in client.search_runs([exp.experiment_id])
        if r.data.tags.get(KIND_TAG) == "seed" and r.data.tags.get(VARIANT_TAG) == "rlfd"
    ]


def training(client_of, cells: int, at_least: int):
    """True once ``cells`` runs each have ``at_least`` score steps in the store."""

    def check():
        with contextlib.suppress(Exception):
            client = client_of()
            runs = seed_runs(client)
            if len(runs) >= cells and all(
                len(steps(client, r.info.run_id)) >= at_least for r in runs
            ):
                return runs
        return None

    return check


@pytest.mark.slow
def test_ray_driver_sigkill_mid_grid_resumes_without_duplicates(tmp_path, server):
    results, episodes = tmp_path / "results", 16
    env = {**ENV, "MLFLOW_TRACKING_URI": server.uri}
    proc, err = launch(grid_args(results, "ray", episodes), env)
    family: set[int] = set()
    try:
        wait_for(training(server.client, 2, 2), 600, "both cells training", proc)
        family = descendants(proc.pid)
        tasks = {pid for pid in family if "ray::ray_task" in command_line(pid)}
        assert len(tasks) == 2, [command_line(pid) for pid in family]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        killed_at = time.monotonic()
        # Nothing the driver started goes on training on its own: the task workers die with
        # the raylet.
        wait_for(lambda: not alive(tasks), 30, "the grid's training tasks to end", every=0.5)
        tasks_gone_s = time.monotonic() - killed_at
        client = server.client()
        before = {r.info.run_id for r in seed_runs(client)}
        assert len(before) == 2
        # The grid again, at once. Ray's idle agents exit later: on finding the raylet gone they
        # report it to the (dead) GCS with a 60 s timeout first
        # (ray._private.utils.publish_error_to_driver); they are waited for while it runs.
        again = subprocess.run(
            grid_args(results, "ray", episodes),
            capture_output=True,
            text=True,
            timeout=900,
            env=env,
        )
        wait_for(lambda: not alive(family), 120, "Ray's processes to end", every=1.0)
        gone_s = time.monotonic() - killed_at
    finally:
        stop(proc)
        kill_all(family)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "Traceback" not in again.stderr
    runs = seed_runs(client)
    assert {r.info.run_id for r in runs} == before, "the cells were resumed, not started again"
    cells = sorted((r.data.tags[VARIANT_TAG], int(r.data.tags[SEED_TAG])) for r in runs)
    assert cells == [("rlfd", 1), ("rlfd", 2)], "one run per cell"
    for run in runs:
        assert run.info.status == "FINISHED"
        assert steps(client, run.info.run_id) == list(range(1, episodes + 1))
    report(
        "Ray driver SIGKILLed mid-grid",
        training_tasks_gone_s=f"{tasks_gone_s:.1f}",
        ray_processes_gone_s=f"{gone_s:.1f}",
        duplicate_runs=0,
        lost="nothing",
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "executor,how",
    [
        ("process", "ctrl-c"),
        ("ray", "sigterm"),
        ("ray", "ctrl-c"),
    ],
    ids=["process-ctrl-c", "ray-sigterm", "ray-ctrl-c"],
)
def test_interrupt_stops_the_grid_cleanly(tmp_path, executor, how):
    from serlfd_cli.grid.ablate import plan
    from serlfd_cli.grid.checkpoints import load_checkpoint
    from serlfd_cli.recipes import load_recipe, recipe_path

    results = tmp_path / "results"
    uri = f"sqlite:///{results.resolve()}/mlflow.db"
    proc, err = launch(grid_args(results, executor, 400), ENV)
    family: set[int] = set()
    try:
        # a bare MlflowClient would create the store itself, racing the grid's own creation
        db = results / "mlflow.db"
        client_of = lambda: MlflowClient(uri) if db.exists() else None  # noqa: E731
        wait_for(training(client_of, 2, 2), 600, "both cells training", proc)
        family = descendants(proc.pid)
        t0 = time.monotonic()
        if how == "ctrl-c":  # a terminal's Ctrl-C: SIGINT to the whole foreground group
            os.killpg(proc.pid, signal.SIGINT)
        else:  # a scheduler's SIGTERM, to the driver
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
        exited = time.monotonic() - t0
        err.join()
        first = err.first("stopping the grid")
        wait_for(lambda: not alive(family), 30, "every worker to end", every=0.2)
        gone = time.monotonic() - t0
    finally:
        stop(proc)
        kill_all(family)
    text = err.text()
    assert proc.returncode == 130, text[-3000:]
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert first is not None, text
    (summary,) = [line for _, line in err.lines if line.startswith("interrupted (")]
    assert "rlfd seed 1" in summary and "rlfd seed 2" in summary, summary
    assert "resume with: serlfd ablate" in summary, summary
    assert exited < 30, f"the grid took {exited:.1f} s to stop"

    client = MlflowClient(uri)
    runs = seed_runs(client)
    assert len(runs) == 2
    for run in runs:
        assert run.info.status == "KILLED", run.info.status + run_logs(results)
        state, _ = load_checkpoint(Path(run.data.tags[RUN_DIR_TAG]))
        assert state["episode"] >= 2, "each worker left its last checkpoint"
        assert state["episode"] < 400
    recipe = load_recipe(
        recipe_path(DOMAIN, AGENT),
        profile="smoke",
        overrides=[
            "train.episodes=400",
            "tracking.checkpoint_every=1",
            "tracking.log_every=1",
            "tracking.rerun_every=0",
        ],
    )
    jobs, skipped, _ = plan(recipe, ["rlfd"], [1, 2], "smoke", results, None, 2, "cpu")
    assert len(jobs) == 2 and all(job.resume for job in jobs) and not skipped
    report(
        f"{how} of a {executor} grid",
        first_message_s=f"{first - t0:.1f}",
        driver_exited_s=f"{exited:.1f}",
        workers_gone_s=f"{gone:.1f}",
        lost="nothing (both runs resume from their checkpoints)",
    )


@pytest.mark.slow
def test_second_ctrl_c_exits_at_once(tmp_path):
    results = tmp_path / "results"
    uri = f"sqlite:///{results.resolve()}/mlflow.db"
    proc, err = launch(grid_args(results, "process", 400), ENV)
    family: set[int] = set()
    try:
        # a bare MlflowClient would create the store itself, racing the grid's own creation
        db = results / "mlflow.db"
        client_of = lambda: MlflowClient(uri) if db.exists() else None  # noqa: E731
        wait_for(training(client_of, 2, 1), 600, "both cells training", proc)
        family = descendants(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        wait_for(lambda: err.first("stopping the grid"), 30, "the first message", proc, every=0.05)
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
        exited = time.monotonic() - t0
        err.join()
        wait_for(lambda: not alive(family), 15, "every worker to end", every=0.2)
    finally:
        stop(proc)
        kill_all(family)
    text = err.text()
    assert proc.returncode == 130, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert exited < 5, exited
    report("second Ctrl-C", exited_s=f"{exited:.2f}")


# --------------------------------------------------------------------------------------------
# 1. An unreachable URI at start
# --------------------------------------------------------------------------------------------


def _in_process(args: list[str]) -> tuple[int, str, float]:
    """``serlfd ARGS`` through the real entry point in this process: (code, stderr, seconds)."""
    import io

    from serlfd_cli.cli import main

    err = io.StringIO()
    saved = sys.argv
    sys.argv = ["serlfd", *map(str, args)]
    t0 = time.monotonic()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                main()
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = saved
    return code, err.getvalue(), time.monotonic() - t0


def one_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_unreachable_uri_at_start_is_one_line_within_15s(tmp_path, monkeypatch):
    refused = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    # A server that takes the connection and never answers (the kernel accepts for listen()).
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(16)
    hung = f"http://127.0.0.1:{silent.getsockname()[1]}"
    try:
        # `serlfd train` as a user types it: a fresh process, the URI from the environment.
        results = tmp_path / "train"
        for uri in (refused, hung):
            t0 = time.monotonic()
            done = subprocess.run(
                [*train_args(results, 2)],
                capture_output=True,
                text=True,
                timeout=900,  # (the import of torch and mlflow is most of it on a busy machine)
                env={**ENV, "MLFLOW_TRACKING_URI": uri},
            )
            took = time.monotonic() - t0
            line = one_line(done.stderr)
            report("unreachable URI at start, serlfd train", uri=uri, seconds=f"{took:.1f}")
            assert done.returncode == 2, done.stderr
            assert uri in line and "does not answer" in line, line
            assert "--tracking-uri" in line and "MLFLOW_TRACKING_URI" in line, line
            assert "--no-track" in line, line
            assert not results.exists(), "nothing is written"
        # ablate, runs and plot: the same line (in this process, so the probe is what is timed).
        # The hung server is tried on two of them (each waits out the probe's 10 s), the refused
        # port on every one.
        for args, uris in (
            (["train", "--domain", DOMAIN, "--profile", "smoke"], (refused, hung)),
            (["ablate", "--domain", DOMAIN, "--variants", "rlfd", "--seeds", "1"], (refused,)),
            (["runs"], (refused, hung)),
            (["plot", "curves"], (refused,)),
            (["plot", "table"], (refused,)),
        ):
            for uri in uris:
                monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
                out = tmp_path / "cmd"
                code, err, took = _in_process([*args, "--results", out])
                line = one_line(err)
                what = f"serlfd {' '.join(args[:2])}, {'hung' if uri == hung else 'refused'}"
                report(f"unreachable URI at start, {what}", seconds=f"{took:.1f}")
                assert code == 2 and uri in line and "does not answer" in line, (args, err)
                assert took < 20, (args, took)  # the probe: 10 s without an answer, + the command
                assert not out.exists(), args
    finally:
        silent.close()
