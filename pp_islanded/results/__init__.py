"""The write stage: the solved state and the ``res_*`` tables written from it.

:mod:`~pp_islanded.results.solved` (the solved state of one solve, the cold write through
pandapower's extraction), :mod:`~pp_islanded.results.steps` and
:mod:`~pp_islanded.results.writer` (the one writer of the covered tables, with a step
axis), :mod:`~pp_islanded.results.droop` (``res_droop``, ``res_island``),
:mod:`~pp_islanded.results.totals`, :mod:`~pp_islanded.results.output_writer`
(pandapower's ``OutputWriter``) and :mod:`~pp_islanded.results.plausibility`.
"""
