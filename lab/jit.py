"""The one compiler switch of the simulation core: numba, without the GIL, cached on disk.

Every compiled function of the lab is decorated with :func:`kernel`. numba compiles the
plain-float code to machine code on first use (a few seconds, then read back from the cache)
and releases the GIL while it runs, so one process can step many sessions from a thread.
``NUMBA_DISABLE_JIT=1`` runs the very same functions as Python, for debugging (slowly).

numba checks a cached function against its own source file only, but a compiled function
carries the code of the functions it calls from other files (the compiled tick holds the
whole plant and every controller): an edit there would leave it stale. So the cache lives in a
folder named after a hash of every source file that compiles (those with ``@kernel``): an edit
anywhere in the core compiles it afresh. The folder is ``lab/__pycache__/numba`` or, if set,
``NUMBA_CACHE_DIR``.

Several processes share that cache (the server's processes behind the proxy, a server and the
command line, the tests' servers): numba's ``save`` reads the index of a function's cached
overloads, picks the first free data-file number and writes the index back, unlocked, so two
processes compiling two overloads of one function at once can both take number 1 and leave an
index whose entry names the other overload's machine code (numba issue 10128, for gufuncs):
the next process to load it runs code compiled for other argument types and crashes. Each save
here holds an exclusive lock on the cache folder (:func:`_locked_save`).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path

import numba
from numba.core import caching

_LAB = Path(__file__).resolve().parent


def _core_stamp() -> str:
    """A hash of the compiled core's source files (their paths and contents)."""
    h = hashlib.sha256()
    for path in sorted(_LAB.rglob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text:
            h.update(path.relative_to(_LAB).as_posix().encode() + b"\0" + text)
    return h.hexdigest()[:16]


numba.config.CACHE_DIR = str(Path(os.environ.get("NUMBA_CACHE_DIR") or _LAB / "__pycache__" / "numba") / _core_stamp())

_numba_save = caching.IndexDataCacheFile.save


def _locked_save(self, key, data) -> None:
    """numba's read-index, pick-a-number, write-index-and-data, one process at a time."""
    os.makedirs(self._cache_path, exist_ok=True)
    with open(os.path.join(self._cache_path, ".save.lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        _numba_save(self, key, data)


caching.IndexDataCacheFile.save = _locked_save

#: Decorator of every compiled function (nopython, no GIL, cached).
kernel = numba.njit(nogil=True, cache=True)
