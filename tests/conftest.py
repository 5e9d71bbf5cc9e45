import contextlib
import logging
import os
import signal

import jax
import pytest
from hypothesis import settings

import nanosat_jax  # noqa: F401  (enables float64 before any test builds arrays)
from nanosat_jax._cache import use_compilation_cache

# The suite is dominated by XLA compilation: the persistent cache makes reruns (and CI on a machine
# that ran the suite before) compile only what changed. NANOSAT_JAX_CACHE="" turns it off.
use_compilation_cache()

# Property tests draw the same examples on every run (seeded from each test), so CI is
# reproducible: a failure is the code's, not the draw's. Loaded before the test modules are
# imported, so a test's own @settings(max_examples=…, deadline=…) still applies on top of it.
# NANOSAT_JAX_HYPOTHESIS=random draws new examples every run (bug hunting: run the domain
# tests many times, then pin what they find with @example).
settings.register_profile("derandomized", derandomize=True)
settings.register_profile("random", derandomize=False)
settings.load_profile(os.environ.get("NANOSAT_JAX_HYPOTHESIS", "derandomized"))

# The files that take longest (XLA compilation), longest first, measured on a fresh cache with 2
# workers. `--dist loadfile` hands whole files to the workers in collection order (pyproject:
# `--no-loadscope-reorder`, else xdist orders them by their number of tests, which put the
# notebooks and the three-test files last): starting the long ones first keeps one worker from
# running a long file alone at the end. Order only; every test still runs.
LONGEST_FIRST = (
    "test_probability_descent.py", "test_full_model_aero.py", "test_descent.py", "test_monte_carlo.py",
    "test_full_model.py", "test_validity.py", "test_optimise.py", "test_closed_form.py", "test_xla_cpu.py",
    "test_notebooks.py", "test_integrate.py", "test_ballistic.py", "test_demo.py", "test_multifidelity.py",
)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's own order is kept


@pytest.fixture
def compilations(caplog):
    """``with compilations() as compiled:`` lists the XLA compilations made inside the block (JAX
    logs a persistent-cache hit as one too, so a warm cache does not hide a new program)."""

    @contextlib.contextmanager
    def watch():
        compiled = []
        with jax.log_compiles(True), caplog.at_level(logging.WARNING, logger="jax"):
            caplog.clear()
            yield compiled
        compiled.extend(r.getMessage() for r in caplog.records if "Finished XLA compilation" in r.getMessage())

    return watch


@pytest.fixture
def file_size_limit():
    """``limit(nbytes)``: from then until ``limit.lift()`` (or the test's end) no file of this
    process may grow past ``nbytes``; a write beyond stores what fits and fails with OSError
    (EFBIG), as on a full disk (RLIMIT_FSIZE, SIGXFSZ ignored). The soft limit is lowered only,
    so it can be restored."""
    resource = pytest.importorskip("resource")  # POSIX
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.getsignal(signal.SIGXFSZ)

    def limit(nbytes):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))

    def lift():
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, handler)

    limit.lift = lift
    yield limit
    lift()
