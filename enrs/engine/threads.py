"""OpenBLAS thread control for the engine's small-matrix work."""

from __future__ import annotations


def _openblas_controls():
    """(get, set) function pairs of every OpenBLAS loaded in this process (Linux; else empty)."""
    import ctypes

    try:
        with open("/proc/self/maps") as fh:
            paths = {ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ".so" in ln}
    except OSError:
        return []
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("", "64_"):
            for prefix in ("scipy_openblas", "openblas"):
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    out.append((get, put))
    return out


class blas_threads:
    """Context manager: limit the loaded OpenBLAS libraries to ``n`` threads, then restore them.

    ``n = None`` leaves the threads alone. The engine works on stacks of small matrices
    (n <= 141): the discretization runs thousands of exponentials of 20-50-state matrices, and
    on a shared two-core machine OpenBLAS threading made them about 50 times slower than one
    thread (an eigh of a (300, 72, 72) stack: 4.4 s against 0.2 s). Parallelism comes from
    worker processes instead. Best effort: does nothing where no OpenBLAS is found.
    """

    def __init__(self, n: int | None):
        self.n = n
        self.saved: list = []

    def __enter__(self):
        if self.n is not None:
            for get, put in _openblas_controls():
                self.saved.append((put, get()))
                put(int(self.n))
        return self

    def __exit__(self, *exc):
        for put, old in self.saved:
            put(old)
        return False
