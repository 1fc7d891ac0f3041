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
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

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

#: Decorator of every compiled function (nopython, no GIL, cached).
kernel = numba.njit(nogil=True, cache=True)
