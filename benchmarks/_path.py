"""Puts this checkout's package first on ``sys.path``: import it before ``nanosat_jax``.

Why: a script run as ``python benchmarks/bench_x.py`` has ``benchmarks/`` as ``sys.path[0]``, so
``import nanosat_jax`` would find the installed (editable) package, which in another worktree or
clone is another checkout's code, and the benchmark would time and record the wrong commit.
"""

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[:1] != [_ROOT]:
    sys.path.insert(0, _ROOT)
