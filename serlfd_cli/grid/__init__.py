"""The grid: seeds of Algorithm 1 run to their end, one or many at once, checkpointed and tracked.

``train.py`` runs one seed to its end (start or resume it, checkpoint it, show each episode to the
run's observers); ``checkpoints.py`` is what a run folder keeps (``checkpoint.pt`` and the
previous one, ``run.json``, the NaN stop, the writable-folder probe); ``runner.py`` one run from
the CLI (device, threads, tracker, progress bar, ``--resume``); ``ablate.py`` the grid of variants
x seeds under one parent run (a process pool or Ray, idempotent); ``progress.py`` a grid's
progress (worker -> JSON file -> a live table or log lines); ``signals.py`` how Ctrl-C and SIGTERM
stop a grid's runs at their checkpoints; ``estimate.py`` the measured time of a grid on this
machine. It may import the algorithm, the agents, the explainers, the envs, the demonstrations
(not their views), tracking and the root modules; never the plots, the studies, the bench or the
CLI, which import it.
"""
