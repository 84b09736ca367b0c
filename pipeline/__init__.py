"""I/O, command line, benchmarks and (later) inference jobs around the `models` package."""

__version__ = "0.1.0"


def cpu_cores() -> int:
    """CPU cores this process may use (its affinity where the OS has one). No JAX import:
    the CLI needs it before JAX starts."""
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def cache_dir() -> str | None:
    """The folder of JAX's persistent compilation cache for `gsh`: `$GSH_CACHE_DIR`, else
    `$XDG_CACHE_HOME/gsh/jax`, else `~/.cache/gsh/jax`; None when `GSH_CACHE_DIR` is set
    empty (cache off)."""
    import os

    if "GSH_CACHE_DIR" in os.environ:
        return os.environ["GSH_CACHE_DIR"] or None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "gsh", "jax")


def compilation_cache() -> None:
    """Turn on JAX's persistent compilation cache in this process (the CLI, each Dask
    worker, the test session), so that a second run of the same job or scene loads its
    compiled programs instead of compiling them again."""
    folder = cache_dir()
    if folder is None:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", folder)
    # small programs too: a job's random draws and the sampler's initialisation compiled in
    # 0.2-0.9 s each on every run with JAX's default of 1 s
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
