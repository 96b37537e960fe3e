"""Time D_RL's sample(64) + update_priorities on a full 200,000-slot robot buffer; report memory.

.venv/bin/python scripts/bench_replay.py [--capacity 200000] [--x-dim 48] [--iters 3000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from serlfd_cli.algorithm.replay import OutcomeBuffer, PrioritizedReplay, ReplayConfig


def fill(
    buf: PrioritizedReplay, rng: np.random.Generator, x_dim: int, n_pred: int, a_dim: int
) -> None:
    for _ in range(20):  # 20 demos of 50 steps
        n = 50
        x = rng.standard_normal((n, x_dim), dtype=np.float32)
        p = np.sign(rng.standard_normal((n, n_pred))).astype(np.float32)
        a = rng.uniform(-1, 1, (n, a_dim)).astype(np.float32)
        buf.add_demos(x, p, a, np.zeros(n), x, p, np.eye(n, dtype=bool)[-1])
    while len(buf) < buf.capacity:  # agent episodes of 100 steps, until full (then wrap once more)
        n = 100
        x = rng.standard_normal((n, x_dim), dtype=np.float32)
        p = np.sign(rng.standard_normal((n, n_pred))).astype(np.float32)
        a = rng.uniform(-1, 1, (n, a_dim)).astype(np.float32)
        buf.add_episode(x, p, a, np.zeros(n), x, p, np.zeros(n, bool), np.eye(n, dtype=bool)[-1])


def timeit(fn, iters: int) -> np.ndarray:
    out = np.empty(iters)
    for i in range(iters):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--capacity", type=int, default=200_000)
    ap.add_argument("--x-dim", type=int, default=48)
    ap.add_argument("--n-pred", type=int, default=10)
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cfg = ReplayConfig(capacity=args.capacity)
    buf = PrioritizedReplay(cfg, (args.x_dim,), np.float32, args.n_pred, (4,), np.float32, rng)
    t0 = time.perf_counter()
    fill(buf, rng, args.x_dim, args.n_pred, 4)
    fill_s = time.perf_counter() - t0
    buf.update_priorities(np.arange(len(buf)), rng.random(len(buf)))

    td = rng.random(args.batch)
    state = {}

    def step():
        b = buf.sample(args.batch)
        buf.update_priorities(b.idx, td)
        state["b"] = b

    def sample_only():
        state["b"] = buf.sample(args.batch)

    def update_only():
        buf.update_priorities(state["b"].idx, td)

    zx, ones_p, za = np.zeros(args.x_dim, np.float32), np.ones(args.n_pred, np.float32), np.zeros(4)

    def add_one():
        buf.add(zx, ones_p, za, 0.0, zx, ones_p, False, False)

    def window_gather():
        b = state["b"]
        for k in ("x", "p", "x2", "p2", "r"):
            buf.gather(k, b.nidx)

    timeit(step, 200)  # warm up
    rows = [
        ("sample + update_priorities", timeit(step, args.iters)),
        ("sample only", timeit(sample_only, args.iters)),
        ("update_priorities only", timeit(update_only, args.iters)),
        ("gather x,p,x2,p2,r over (B, n) window", timeit(window_gather, args.iters)),
        ("add (one transition)", timeit(add_one, args.iters)),
    ]
    print(
        f"D_RL capacity {args.capacity}, x {args.x_dim} float32, {args.n_pred} predicates, "
        f"batch {args.batch}, n_step {cfg.n_step}; filled in {fill_s:.2f} s"
    )
    for name, us in rows:
        print(
            f"  {name:40s} median {np.median(us):7.1f} us   mean {us.mean():7.1f} us   p99 {np.percentile(us, 99):7.1f} us"
        )
    print(f"  memory_bytes(): {buf.memory_bytes() / 2**20:.1f} MiB")

    pac = PrioritizedReplay(
        ReplayConfig(capacity=50_000, n_step=3), (9, 36, 100), np.uint8, 2, (), np.int64, rng
    )
    out = OutcomeBuffer(10_000, (9, 36, 100), np.uint8, 2, (), np.int64, rng)
    print(
        f"  Pacman D_RL 50,000 frames memory_bytes(): {pac.memory_bytes() / 2**30:.2f} GiB (committed as it fills)"
    )
    print(
        f"  Pacman OutcomeBuffer 10,000 memory_bytes(): {out.memory_bytes() / 2**30:.2f} GiB each"
    )


if __name__ == "__main__":
    main()
