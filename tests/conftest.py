import jax
import pytest

jax.config.update("jax_enable_x64", True)


def pytest_configure(config):
    # the suite compiles the same programs in many tests and in the CLI's subprocesses:
    # one persistent compilation cache (the CLI's, GSH_CACHE_DIR or the user's cache
    # folder) serves them all, so each program compiles once per machine
    from pipeline import compilation_cache

    compilation_cache()


@pytest.fixture(scope="session")
def params():
    import models

    return models.default_params()
