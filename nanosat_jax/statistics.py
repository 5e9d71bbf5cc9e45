"""Distribution functions, densities and numerical characteristics of Monte Carlo samples.

`summarize` needs all the samples; `StreamingSummary` gives the same numbers from a stream of
blocks in memory independent of the number of samples: the mean, std, skewness and kurtosis
exactly (to rounding), by merging each block's central moments (Chan, Golub & LeVeque 1979 for
the mean and the second moment; Pébay 2008 for the third and fourth), the min and max exactly,
and the percentiles from a histogram on a fixed `HistogramGrid` merged over the blocks, each
within half a bin of the exact (numpy "linear") percentile.
"""

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from jaxtyping import ArrayLike

__all__ = [
    "block_statistics",
    "ecdf",
    "histogram_density",
    "HistogramGrid",
    "kde_density",
    "PERCENTILES",
    "StreamingSummary",
    "summarize",
]

PERCENTILES = (1, 5, 10, 25, 50, 75, 90, 95, 99)
"""The percentiles (%) the summaries report."""


def ecdf(samples: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Empirical distribution function: sorted values x and P(X ≤ x) = i/n (NaN dropped)."""
    x = np.sort(np.asarray(samples, dtype=np.float64).ravel())
    x = x[np.isfinite(x)]
    return x, np.arange(1, x.size + 1) / x.size


def histogram_density(samples: ArrayLike, bins: int | np.ndarray = 50, range: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Histogram estimate of the density: (bin centres, density) integrating to 1."""
    x = np.asarray(samples, dtype=np.float64).ravel()
    density, edges = np.histogram(x[np.isfinite(x)], bins=bins, range=range, density=True)
    return 0.5 * (edges[1:] + edges[:-1]), density


def kde_density(samples: ArrayLike, grid: ArrayLike, bandwidth: float | None = None) -> np.ndarray:
    """Gaussian kernel density estimate on ``grid`` (Silverman's bandwidth by default).

    Evaluated in blocks so 10⁶ samples × 10³ grid points stay within memory.
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    grid = np.asarray(grid, dtype=np.float64)
    if x.size < 2:
        raise ValueError("a kernel density estimate needs at least two finite samples")
    if bandwidth is None:
        iqr = np.subtract(*np.percentile(x, [75, 25]))
        spread = min(np.std(x, ddof=1), iqr / 1.34) if iqr > 0 else np.std(x, ddof=1)
        bandwidth = 0.9 * spread * x.size ** (-0.2)
    if not bandwidth > 0:
        raise ValueError(f"bandwidth must be positive, got {bandwidth}")
    out = np.zeros_like(grid)
    for start in range(0, x.size, 20_000):
        z = (grid[:, None] - x[None, start : start + 20_000]) / bandwidth
        out += np.exp(-0.5 * z**2).sum(axis=1)
    return out / (x.size * bandwidth * np.sqrt(2 * np.pi))


def summarize(samples: ArrayLike, percentiles: Sequence[float] = PERCENTILES) -> dict:
    """Mean, std, skewness, excess kurtosis, min/max and percentiles of the finite samples.

    ``count`` counts all samples, ``finite`` the ones the statistics use (e.g. β̄ is NaN-free by
    construction in this library, but a user-supplied array may not be).
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    count = x.size
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise ValueError("no finite samples to summarize")
    mean = x.mean()
    std = x.std(ddof=1) if x.size > 1 else 0.0
    centred = x - mean
    m2 = np.mean(centred**2)
    skew = np.mean(centred**3) / m2**1.5 if m2 > 0 else 0.0
    kurt = np.mean(centred**4) / m2**2 - 3.0 if m2 > 0 else 0.0
    return {
        "count": int(count),
        "finite": int(x.size),
        "mean": float(mean),
        "std": float(std),
        "skewness": float(skew),
        "excess_kurtosis": float(kurt),
        "min": float(x.min()),
        "max": float(x.max()),
        "percentiles": {str(p): float(v) for p, v in zip(percentiles, np.percentile(x, percentiles))},
    }


@dataclasses.dataclass(frozen=True)
class HistogramGrid:
    """Fixed bins of a streamed histogram, in the unit ``unit`` of the values.

    ``kind="linear"``: bins of width ``step`` from ``lo`` up to ``hi``. ``kind="log"``: a first
    bin [0, lo), then bins [lo·stepᵏ, lo·stepᵏ⁺¹) up to ``hi`` (a relative resolution
    ``step − 1``), for positive quantities spanning decades. A value outside the grid is counted
    in the nearest end bin (and in ``outside`` of the summary).
    """

    kind: str
    lo: float
    hi: float
    step: float
    unit: str = ""

    def __post_init__(self):
        if self.kind not in ("linear", "log"):
            raise ValueError(f"HistogramGrid.kind must be 'linear' or 'log', got {self.kind!r}")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.hi > self.lo and (self.kind == "linear" or self.lo > 0)):
            raise ValueError(f"HistogramGrid needs finite lo < hi (lo > 0 for 'log'), got lo={self.lo}, hi={self.hi}")
        if not (math.isfinite(self.step) and self.step > (1.0 if self.kind == "log" else 0.0)):
            raise ValueError(f"HistogramGrid.step must be > {1 if self.kind == 'log' else 0} for {self.kind!r}, got {self.step}")

    @classmethod
    def linear(cls, lo: float, hi: float, width: float, unit: str = "") -> "HistogramGrid":
        return cls("linear", float(lo), float(hi), float(width), unit)

    @classmethod
    def log(cls, lo: float, hi: float, ratio: float, unit: str = "") -> "HistogramGrid":
        return cls("log", float(lo), float(hi), float(ratio), unit)

    @property
    def bins(self) -> int:
        if self.kind == "linear":
            return math.ceil((self.hi - self.lo) / self.step - 1e-9)
        return 1 + math.ceil(math.log(self.hi / self.lo) / math.log(self.step) - 1e-9)

    def index(self, x: np.ndarray) -> tuple[np.ndarray, int]:
        """Bin of every value (clipped to the grid) and how many values lie outside it."""
        j, outside = self._bins(np.asarray(x, dtype=np.float64), np)
        return j, int(np.count_nonzero(outside))

    def _bins(self, x, xp):
        """(bin of every finite value, clipped to the grid; is it outside the grid), in the array
        namespace ``xp`` (numpy, or jax.numpy inside a compiled block)."""
        if self.kind == "linear":
            raw = xp.floor((x - self.lo) / self.step)
            outside = (x < self.lo) | (x > self.hi)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                raw = xp.where(x < self.lo, 0.0, 1.0 + xp.floor(xp.log(xp.maximum(x, self.lo) / self.lo) / math.log(self.step)))
            outside = (x < 0) | (x > self.hi)
        return xp.clip(xp.where(xp.isfinite(raw), raw, 0.0), 0, self.bins - 1).astype(xp.int64), outside

    def bounds(self, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper edges of bins ``j``."""
        j = np.asarray(j, dtype=np.float64)
        if self.kind == "linear":
            return self.lo + j * self.step, self.lo + (j + 1) * self.step
        lower = np.where(j == 0, 0.0, self.lo * self.step ** (j - 1))
        return lower, self.lo * self.step**j

    def describe(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        if self.kind == "linear":
            return f"{self.bins} bins of {self.step:.4g}{u} on [{self.lo:.6g}, {self.hi:.6g}]{u}"
        return (f"{self.bins} bins: [0, {self.lo:.4g}){u}, then bins of relative width {self.step - 1:.2g} "
                f"up to {self.hi:.4g}{u}")


def _merge_moments(a, b):
    """Chan et al.'s pairwise merge of (n, mean, M2), with Pébay's terms for M3 and M4 (Mk: sums
    of k-th powers of deviations from the mean); arrays merge elementwise."""
    na, ma, m2a, m3a, m4a = a
    nb, mb, m2b, m3b, m4b = b
    n = na + nb
    safe = np.where(n > 0, n, 1.0)
    d = mb - ma
    wa, wb = na / safe, nb / safe
    mean = ma + d * wb
    m2 = m2a + m2b + d**2 * na * wb
    m3 = m3a + m3b + d**3 * na * wb * (wa - wb) + 3.0 * d * (wa * m2b - wb * m2a)
    m4 = (m4a + m4b + d**4 * na * wb * (wa**2 - wa * wb + wb**2)
          + 6.0 * d**2 * (wa**2 * m2b + wb**2 * m2a) + 4.0 * d * (wa * m3b - wb * m3a))
    return n, mean, m2, m3, m4


def block_statistics(x: ArrayLike, valid: ArrayLike | None = None, grid: HistogramGrid | None = None) -> dict:
    """What `StreamingSummary.merge` needs of one block ``x`` (n, *shape): the number of rows, the
    finite count, mean and central moment sums M2…M4, min and max of each column and, with a
    ``grid``, the histogram of the finite values and how many lie outside it. Only the rows where
    ``valid`` (n,) is true count. Numpy arrays in, numpy out; JAX arrays (also traced, inside a
    compiled block) in, JAX out."""
    import jax
    import jax.numpy as jnp

    xp = jnp if isinstance(x, jax.Array) else np
    x = xp.asarray(x, dtype=xp.float64)
    rows = xp.ones(x.shape[:1], bool) if valid is None else xp.asarray(valid, bool)
    ok = xp.isfinite(x) & rows.reshape(rows.shape + (1,) * (x.ndim - 1))
    nb = ok.sum(axis=0).astype(xp.float64)
    mean = xp.where(ok, x, 0.0).sum(axis=0) / xp.where(nb > 0, nb, 1.0)
    d = xp.where(ok, x - mean, 0.0)
    d2 = d * d
    out = {"count": rows.sum(), "finite": nb, "mean": mean, "m2": d2.sum(axis=0), "m3": (d2 * d).sum(axis=0),
           "m4": (d2 * d2).sum(axis=0), "min": xp.min(xp.where(ok, x, xp.inf), axis=0, initial=xp.inf),
           "max": xp.max(xp.where(ok, x, -xp.inf), axis=0, initial=-xp.inf)}
    if grid is not None:
        if x.ndim != 1:
            raise ValueError(f"block_statistics: a histogram needs scalar samples (shape (n,)), got {x.shape}")
        j, outside = grid._bins(x, xp)
        if xp is np:
            out["histogram"] = np.bincount(j[ok], minlength=grid.bins).astype(np.int64)
        else:
            out["histogram"] = jnp.zeros(grid.bins, jnp.int64).at[j].add(ok.astype(jnp.int64))
        out["outside"] = (outside & ok).sum()
    return out


class StreamingSummary:
    """The statistics of `summarize`, accumulated block by block in memory independent of the count.

    ``add(x)`` takes a block of shape (n, *shape): columns are summarized separately (the
    histogram, and so the percentiles, only for ``shape=()`` and a ``grid``). NaN and ±inf are
    counted in ``count`` but not used, as in `summarize`.
    """

    def __init__(self, grid: HistogramGrid | None = None, shape: tuple[int, ...] = ()):
        if grid is not None and shape != ():
            raise ValueError(f"StreamingSummary: a histogram needs scalar samples (shape ()), got shape {shape}")
        self.grid, self.shape = grid, tuple(shape)
        zero = np.zeros(self.shape)
        self.count = 0
        self._moments = (zero, zero, zero, zero, zero)
        self.min, self.max = np.full(self.shape, np.inf), np.full(self.shape, -np.inf)
        self.histogram = None if grid is None else np.zeros(grid.bins, np.int64)
        self.outside = 0

    def add(self, x: ArrayLike) -> None:
        """Add a block ``x`` of shape (n, *shape)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[1:] != self.shape:
            raise ValueError(f"StreamingSummary.add: block of shape {x.shape}, expected (n, *{self.shape})")
        self.merge(block_statistics(x, grid=self.grid))

    def merge(self, block: dict) -> None:
        """Add a block summarized by `block_statistics` (with this summary's grid), e.g. inside a
        compiled study block, so that only these few numbers leave it."""
        block = {k: np.asarray(v) for k, v in block.items()}
        if block["mean"].shape != self.shape or ("histogram" in block) != (self.histogram is not None):
            raise ValueError("StreamingSummary.merge: the block statistics are of another shape or grid")
        self.count += int(block["count"])
        self._moments = _merge_moments(self._moments, tuple(block[k] for k in ("finite", "mean", "m2", "m3", "m4")))
        self.min, self.max = np.fmin(self.min, block["min"]), np.fmax(self.max, block["max"])
        if self.histogram is not None:
            self.histogram += block["histogram"]
            self.outside += int(block["outside"])

    @property
    def finite(self) -> np.ndarray | float:
        """Number of finite samples added so far, per column (shape ``shape``; a float count)."""
        return self._moments[0]

    @property
    def mean(self) -> np.ndarray | float:
        """Mean of the finite samples, per column (shape ``shape``), in the samples' units."""
        return self._moments[1]

    @property
    def std(self) -> np.ndarray | float:
        """Sample standard deviation (ddof = 1; 0 for a single sample), per column (shape
        ``shape``), in the samples' units."""
        n, m2 = self._moments[0], self._moments[2]
        return np.sqrt(np.where(n > 1, m2 / np.where(n > 1, n - 1, 1.0), 0.0))

    def percentile(self, q: ArrayLike) -> np.ndarray:
        """Percentiles q (%) from the histogram: numpy's linear interpolation between the order
        statistics around rank q/100·(n − 1), each taken at its bin's centre, so the result is
        within half a bin width of the exact percentile (for values on the grid)."""
        if self.histogram is None:
            raise ValueError("StreamingSummary.percentile needs a histogram grid")
        n = int(self.finite)
        if n == 0:
            raise ValueError("no finite samples to summarize")
        cum = np.cumsum(self.histogram)
        rank = np.asarray(q, dtype=np.float64) / 100.0 * (n - 1)
        k = np.floor(rank)
        frac = rank - k
        k1 = np.minimum(k + 1, n - 1)

        def order_statistic(i):
            # The i-th smallest value at its bin's centre; the smallest and largest are known exactly.
            lo, hi = self.grid.bounds(np.searchsorted(cum, i, side="right"))
            return np.where(i == 0, self.min, np.where(i == n - 1, self.max, 0.5 * (lo + hi)))

        value = (1.0 - frac) * order_statistic(k) + frac * order_statistic(k1)
        return np.clip(value, self.min, self.max)

    def summary(self, percentiles: Sequence[float] = PERCENTILES, exact: ArrayLike | None = None) -> dict:
        """`summarize`'s dict (scalar samples), with ``method`` saying how each statistic was
        computed. ``exact``: all the samples, if kept, for exact percentiles."""
        if self.shape != ():
            raise ValueError("StreamingSummary.summary needs scalar samples; read mean/std of columns directly")
        n, mean, m2, m3, m4 = (float(v) for v in self._moments)
        if n == 0:
            raise ValueError("no finite samples to summarize")
        skew = (m3 / n) / (m2 / n) ** 1.5 if m2 > 0 else 0.0
        kurt = (m4 / n) / (m2 / n) ** 2 - 3.0 if m2 > 0 else 0.0
        method = {"mean_std_skewness_kurtosis": "exact: block moments merged (Chan et al. 1979; Pébay 2008)",
                  "min_max": "exact"}
        if exact is not None:
            x = np.asarray(exact, dtype=np.float64).ravel()
            values = np.percentile(x[np.isfinite(x)], percentiles)
            method["percentiles"] = "exact: numpy.percentile of the kept samples"
        elif self.histogram is not None:
            values = self.percentile(percentiles)
            method["percentiles"] = (f"histogram merged over blocks, {self.grid.describe()}; each percentile "
                                     f"within half a bin of the exact one ({self.outside} samples outside the grid)")
        else:
            raise ValueError("StreamingSummary.summary: percentiles need a histogram grid or the exact samples")
        return {
            "count": int(self.count),
            "finite": int(n),
            "mean": mean,
            "std": float(self.std),
            "skewness": float(skew),
            "excess_kurtosis": float(kurt),
            "min": float(self.min),
            "max": float(self.max),
            "percentiles": {str(p): float(v) for p, v in zip(percentiles, values)},
            "method": method,
        }
