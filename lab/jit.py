"""The one compiler switch of the simulation core: numba, without the GIL, cached on disk.

Every compiled function of the lab is decorated with :func:`kernel`. numba compiles the
plain-float code to machine code on first use (a few seconds, then read back from the cache
beside the sources) and releases the GIL while it runs, so one process can step many
sessions from a thread. ``NUMBA_DISABLE_JIT=1`` runs the very same functions as Python, for
debugging (slowly).
"""

from __future__ import annotations

import numba

#: Decorator of every compiled function (nopython, no GIL, cached).
kernel = numba.njit(nogil=True, cache=True)
