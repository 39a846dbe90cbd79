"""``python -m agents.bench``: the controller kernel benchmark's old spelling.

The benchmark is ``experiments.bench.kernel`` (``python -m experiments.bench.kernel``);
this alias only runs it as a program and defines nothing, so importing ``agents`` never
imports ``experiments``.
"""

if __name__ == "__main__":
    import runpy

    runpy.run_module("experiments.bench.kernel", run_name="__main__", alter_sys=True)
