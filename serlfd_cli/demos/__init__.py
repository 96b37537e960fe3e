"""Demonstrations: their file format, and how a person (or a scripted expert) records them.

``format.py`` is demonstration format v1 (``Trajectory``, ``DemoMeta``, save / load / validate,
atomic writes); ``transitions.py`` the fields of one transition, defined once for the format, the
replay and the rollouts; ``minari.py`` the export to and import from Minari datasets;
``collector.py`` the keyboard teleoperation (key maps, key sources, the ``Collector``);
``collect.py`` the ``serlfd collect`` and ``check-demos`` commands; ``views/`` what a person sees
while collecting (the Collector calls its views). It may import the envs, the errors, the package
root (its version) and ``tracking.rerun`` (the live Rerun view's calls); never torch, the agents,
the algorithm, the grid or the plots: the algorithm imports it (its demonstrations and the fields
of a transition), not the other way round.
"""
