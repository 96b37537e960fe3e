"""What serlfd takes from the machine it runs on: the kernels its numbers come from
(``numerics``: portable or native, and the machine record of a run) and files written safely in
folders it may not own (``files``: no write through a planted link, one line for a full disk).

It imports nothing of serlfd but ``errors``, and nothing heavy at import: ``numerics`` must be
set before numpy and torch load.
"""
