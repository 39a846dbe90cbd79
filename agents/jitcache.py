"""Keep numba's on-disk cache of the smoother kernels consistent with their sources.

numba keys a cached function by its own source file only, but the kernels in
``smoother.py`` inline ``model.py`` and ``reference.py``: after an edit of those
alone, a stale compiled kernel would be loaded silently. The kernels of those
files are therefore cached by :class:`ContentLocator` (``install``): in a
directory named by a hash of the kernel sources' contents
(``KERNEL_SOURCES``), under ``$NUMBA_CACHE_DIR`` or the user's cache
directory, with that hash as numba's source stamp. An edit compiles anew; the
same code reinstalled elsewhere (another checkout, a wheel) finds its kernels;
file times and paths play no part.

The kernels are compiled for a fixed CPU, numba's ``generic`` x86-64 target
(``NUMBA_CPU_NAME=generic``, set by ``install`` unless the user chose a
CPU): numba's index key holds the CPU name and features, so the cache does not
depend on the host either, and on the 2-core development machine the generic
code ran the smoother 1.25-1.45x faster than code tuned for the host, with
bit-identical results (alternating processes, docs/benchmarks.md). ``refresh`` still removes stale in-tree cache files
of the package (other modules, and files of earlier versions).

The kernels that call a reference law are compiled once per law
(:func:`specialise`): a copy of the template function whose global
``reference_law`` (or a specialised callee) is bound to the law, cached under
its own name ``<template>__<law_suffix>``. The suffix carries a hash of the
file that defines the law, so a user's edit of their law compiles anew
instead of loading the old law's kernel; the files of the law's earlier
versions are removed.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import re
import types
from pathlib import Path

KERNEL_SOURCES = ("reference.py", "model.py", "smoother.py", "iterated.py", "jitcache.py")
JIT_OPTIONS = {"cache": True, "error_model": "numpy", "no_cfunc_wrapper": True}
INLINE = dict(JIT_OPTIONS, inline="always")
HELPER = dict(JIT_OPTIONS, no_cpython_wrapper=True)
"""Options of private kernel helpers called only from compiled code: no cpython wrapper to lower,
optimise and emit (first-run compile time). Such a function cannot be called from Python (numba
does not refuse it: the process crashes), so functions Python calls keep ``JIT_OPTIONS``."""
"""Options of small kernel helpers: numba inlines them into their callers (no library of their own to
optimise and to generate machine code for: first-run compile time)."""
PACKAGE_DIR = Path(__file__).resolve().parent
CPU_NAME = "generic"


@functools.lru_cache(maxsize=None)
def kernel_digest(package_dir: Path = PACKAGE_DIR) -> str:
    """sha256 of the kernel sources' contents, hex (names the cache directory)."""
    digest = hashlib.sha256()
    for name in KERNEL_SOURCES:
        digest.update(name.encode() + b"\0" + (package_dir / name).read_bytes())
    return digest.hexdigest()


def kernel_cache_dir(package_dir: Path = PACKAGE_DIR, package: str = __package__) -> Path:
    """Where the kernels of these sources are cached: ``<root>/<package>-kernels-<digest[:16]>``,
    root = $NUMBA_CACHE_DIR, else $XDG_CACHE_HOME or ~/.cache. The package's name is
    part of it: numba's cached code refers to its module by name."""
    root = os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    return Path(root) / f"{package}-kernels-{kernel_digest(package_dir)[:16]}"


def install() -> None:
    """Fix the CPU target (unless set) and register :class:`ContentLocator`; idempotent.

    Called by the kernel modules before they define compiled functions. The CPU
    is fixed only if numba has not compiled anything yet in this process
    (its CPU target machine is made once); otherwise the kernels compile for
    what numba already uses, and are cached under that key.
    """
    import numba  # noqa: F401  (here: ``import agents`` stays light)
    from numba.core import caching, config, registry

    if ("NUMBA_CPU_NAME" not in os.environ and config.CPU_NAME is None
            and "_toplevel_target_context" not in vars(registry.cpu_target)):
        config.CPU_NAME = CPU_NAME
        config.CPU_FEATURES = ""
    locator = _content_locator()
    if locator not in caching.CacheImpl._locator_classes:
        caching.CacheImpl._locator_classes.insert(0, locator)
        _prune(kernel_cache_dir())


STALE_DAYS = 14


def _prune(current: Path) -> None:
    """Mark ``current`` used now; remove sibling kernel caches unused for STALE_DAYS
    (other versions of the sources: a few MB each)."""
    import shutil
    import time

    try:
        if current.is_dir():
            os.utime(current)
        old = time.time() - STALE_DAYS * 86400
        for d in current.parent.glob(f"{__package__}-kernels-*"):
            if d != current and d.is_dir() and d.stat().st_mtime < old:
                shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass


@functools.lru_cache(maxsize=None)
def _content_locator():
    from numba.core.caching import _CacheLocator

    class ContentLocator(_CacheLocator):
        """numba cache locator for the functions of ``KERNEL_SOURCES`` (module docstring)."""

        def __init__(self, py_func, py_file):
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(kernel_cache_dir(PACKAGE_DIR, py_func.__module__.split(".")[0]))
            self._stamp = kernel_digest()

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return self._stamp

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            path = Path(py_file).resolve()
            if path.parent != PACKAGE_DIR or path.name not in KERNEL_SOURCES:
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None        # not writable: numba's own locators decide
            return self

    return ContentLocator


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
    source = Path(template.__code__.co_filename)
    _drop_other_versions(source.stem, kernel_cache_dir(source.resolve().parent, template.__module__.split(".")[0]),
                         func.__qualname__)
    import numba  # here, not at the top: ``import agents`` (its __init__ refreshes the cache) stays light

    options = dict(JIT_OPTIONS if options is None else options)
    if inline:
        options["inline"] = "always"
    return numba.njit(**options)(func)


def _drop_other_versions(module: str, cache: Path, qualname: str) -> None:
    stem, _, current = qualname.rpartition("_")    # current = this law's source hash
    for f in cache.glob(f"{module}.{stem}_*"):
        rest = f.name[len(f"{module}.{stem}_"):]
        if re.match(r"[0-9a-f]{12}-", rest) and not rest.startswith(current):
            _unlink(f)


def _unlink(f: Path) -> bool:
    try:
        f.unlink()
        return True
    except OSError:  # another process removed it first, or a read-only install
        return False
