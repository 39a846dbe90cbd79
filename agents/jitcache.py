"""Keep numba's on-disk cache of the smoother kernels consistent with their sources.

numba keys a cached function by its own source file only, but the kernels in
``smoother.py`` inline ``model.py`` and ``reference.py``: after an edit of those
alone, a stale compiled kernel would be loaded silently. A stamp of all three
files' contents is kept beside the cache; when it differs, the package's cache
files are removed and the kernels recompile (once, ~10-20 s).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

KERNEL_SOURCES = ("reference.py", "model.py", "smoother.py")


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
            try:
                f.unlink()
                dropped = True
            except OSError:  # another process removed it first, or a read-only install
                pass
    try:
        cache.mkdir(exist_ok=True)
        stamp_file.write_text(stamp)
    except OSError:
        pass
    return dropped
