"""The benchmarks behind ``make bench``: the pieces of ``scripts/bench.py``, one module per thing
measured. A wing on top of everything: it may import any module of the package, and none imports
it (only ``scripts/bench*.py`` and ``tests/test_bench.py`` do).

settings.py    the domain, the seed, torch's settings, recipes and ``--tiny`` overrides
demos.py       the demonstrations every arm trains from
arms.py        an arm (one timed thing), rounds side by side, the round-by-round ratio
checks.py      the targets, and one comparison's verdict (table line and JSON)
throughput.py  sections 1-3: ours vs SB3, vs the floor, +SE vs without
floor.py       section 2's floors: bare env steps + bare TD3 updates, and + our TD3fD update
env.py         section 4: env.step vs its raw IK + physics
tracking.py    section 5: train() with MLflow and Rerun on vs off
memory.py      section 6: peak resident memory with full buffers, in a fresh process
machine.py     the machine and git state the report records
"""
