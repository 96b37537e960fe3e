"""Studies: the paper's claims as files, a committed ledger of their runs, and the verdicts.

A study file (``studies/<name>.yaml``, :mod:`.schema`) states a question, its arms and seeds, and
the rule that will answer it, before any run. ``serlfd study run`` trains the cells the ledger
lacks on the grid of ``serlfd ablate``; every finished run's history goes into the study's
ledger (``results/<name>/ledger/``, :mod:`.ledger`), which is committed. ``serlfd study report``
rebuilds the study's tables, figures and verdicts from the ledger alone (:mod:`.stats`,
:mod:`.report`), so a fresh checkout with no MLflow store can check every number.
"""
