import jax
import pytest

jax.config.update("jax_enable_x64", True)


def pytest_configure(config):
    # the suite compiles the same programs in many tests and in the CLI's subprocesses:
    # one persistent compilation cache (the CLI's, GSH_CACHE_DIR or the user's cache
    # folder) serves them all, so each program compiles once per machine
    from pipeline.cli import cache_dir

    folder = cache_dir()
    if folder is not None:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@pytest.fixture(scope="session")
def params():
    import models

    return models.default_params()
