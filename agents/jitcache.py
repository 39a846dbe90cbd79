"""Keep numba's on-disk cache of the smoother kernels consistent with their sources.

numba keys a cached function by its own source file only, but the kernels in
``smoother.py`` inline ``model.py`` and ``reference.py``: after an edit of those
alone, a stale compiled kernel would be loaded silently. A stamp of all three
files' contents is kept beside the cache; when it differs, the package's cache
files are removed and the kernels recompile (once, a few seconds).

The kernels that call a reference law are compiled once per law
(:func:`specialise`): a copy of the template function whose global
``reference_law`` (or a specialised callee) is bound to the law, cached under
its own name ``<template>__<law_suffix>``. The suffix carries a hash of the
file that defines the law, so a user's edit of their law compiles anew
instead of loading the old law's kernel; the files of the law's earlier
versions are removed.
"""

from __future__ import annotations

import hashlib
import inspect
import re
import types
from pathlib import Path

KERNEL_SOURCES = ("reference.py", "model.py", "smoother.py")
JIT_OPTIONS = {"cache": True, "error_model": "numpy"}


def refresh(package_dir: Path) -> bool:
    """Drop stale cache files of the package's kernels; True if any were dropped."""
    cache = package_dir / "__pycache__"
    digest = hashlib.sha256()
    for name in KERNEL_SOURCES:
        digest.update((package_dir / name).read_bytes())
    stamp = digest.hexdigest()
    stamp_file = cache / "numba-kernels.stamp"
    try:
        if stamp_file.read_text() == stamp:
            return False
    except OSError:
        pass
    dropped = False
    for pattern in ("*.nbi", "*.nbc"):
        for f in cache.glob(pattern):
            dropped |= _unlink(f)
    try:
        cache.mkdir(exist_ok=True)
        stamp_file.write_text(stamp)
    except OSError:
        pass
    return dropped


def law_suffix(spec: str, law) -> str:
    """``<module>_<function>_<hash of the law's source file>``, a valid identifier."""
    name = re.sub(r"\W", "_", spec)
    try:
        source = Path(inspect.getsourcefile(law.py_func)).read_bytes()
    except (OSError, TypeError):   # no file (e.g. defined in a notebook): the code itself
        source = law.py_func.__code__.co_code
    return f"{name}_{hashlib.sha256(source).hexdigest()[:12]}"


def specialise(template, suffix: str, inline: bool = False, options: dict | None = None, name: str = "",
               **bindings):
    """A numba dispatcher of the plain function ``template`` with globals rebound.

    inline: numba inlines the function into its callers (``inline="always"``):
    no call, so no reference counting of its array arguments at each call.
    ``bindings`` replace globals of the template (the law, or callees that are
    themselves specialised); the copy is cached on disk as
    ``<module>.<qualname>[_<name>]__<suffix>`` (name: a variant of the same
    template and law, e.g. a mode's), and cache files of the same template
    and law name with another source hash are removed. options: numba.njit's
    options instead of ``JIT_OPTIONS``.
    """
    glb = dict(template.__globals__)
    glb.update(bindings)
    func = types.FunctionType(template.__code__, glb, template.__name__,
                              template.__defaults__, template.__closure__)
    variant = f"_{name}" if name else ""
    func.__qualname__ = f"{template.__qualname__}{variant}__{suffix}"
    func.__module__ = template.__module__
    func.__doc__ = template.__doc__
    _drop_other_versions(Path(template.__code__.co_filename), func.__qualname__)
    import numba  # here, not at the top: ``import agents`` (its __init__ refreshes the cache) stays light

    options = dict(JIT_OPTIONS if options is None else options)
    if inline:
        options["inline"] = "always"
    return numba.njit(**options)(func)


def _drop_other_versions(source: Path, qualname: str) -> None:
    stem, _, current = qualname.rpartition("_")    # current = this law's source hash
    for f in (source.parent / "__pycache__").glob(f"{source.stem}.{stem}_*"):
        rest = f.name[len(f"{source.stem}.{stem}_"):]
        if re.match(r"[0-9a-f]{12}-", rest) and not rest.startswith(current):
            _unlink(f)


def _unlink(f: Path) -> bool:
    try:
        f.unlink()
        return True
    except OSError:  # another process removed it first, or a read-only install
        return False
