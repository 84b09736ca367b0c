"""I/O, command line, benchmarks and (later) inference jobs around the `models` package."""

__version__ = "0.1.0"


def cpu_cores() -> int:
    """CPU cores this process may use (its affinity where the OS has one). No JAX import:
    the CLI needs it before JAX starts."""
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
