"""``leadthrough study``: a Monte Carlo over simulated operators pushing towards the workspace boundaries.

Modules, one concern each: :mod:`~leadthrough.study.sampling` (the operators, their populations
and the near-boundary tasks), :mod:`~leadthrough.study.strategies` (the strategies and their
ablations), :mod:`~leadthrough.study.tuning` (predictive's and repulsive's parameters, chosen with
the same effort on a tuning seed), :mod:`~leadthrough.study.simulate` (one run: the cores, the
operator core and the FMU in one process), :mod:`~leadthrough.study.design` (the task sets of one
study), :mod:`~leadthrough.study.stats` (paired tests, bootstrap, logistic fit),
:mod:`~leadthrough.study.results` (aggregation, ``results.json``), :mod:`~leadthrough.study.report`
(``report.md``), :mod:`~leadthrough.study.figures`, :mod:`~leadthrough.study.runner` (serial,
process pool, Dask; the CLI) and :mod:`~leadthrough.study.distributed` (the same run on the
distributed system).
"""
