"""Experiments on the runtime: seeded batches of episodes (``batch``), the paper's
figures and tables regenerated into ``results/`` (``reproduce``), and the
runtime's benchmark (``bench``). They start runs through ``launch.runner``;
``launch`` never imports them except to dispatch its ``batch``/``reproduce`` verbs.
"""
