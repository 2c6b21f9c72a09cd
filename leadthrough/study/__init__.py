"""``leadthrough study``: a Monte Carlo over simulated operators pushing towards the workspace boundaries.

Modules, one concern each: :mod:`~leadthrough.study.sampling` (the operators),
:mod:`~leadthrough.study.strategies` (baseline, paper, predictive, repulsive),
:mod:`~leadthrough.study.simulate` (one run: the cores, the operator core and the FMU in one
process), :mod:`~leadthrough.study.results` (aggregation, ``results.json``),
:mod:`~leadthrough.study.figures`, :mod:`~leadthrough.study.runner` (serial, process pool, Dask;
the CLI) and :mod:`~leadthrough.study.distributed` (the same run on the distributed system).
"""
