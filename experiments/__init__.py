"""Experiments on the runtime: seeded batches of episodes (``batch``), the paper's
figures and tables regenerated into ``results/`` (the ``reproduce`` package), the
benchmarks (the ``bench`` package, one module per benchmark) and the in-process
episode's command line (``inprocess``). They start runs through ``launch``;
``launch`` never imports them except to dispatch its ``batch``/``reproduce`` verbs.
"""
