"""Distribution functions, densities and numerical characteristics of Monte Carlo samples."""

import numpy as np
from jaxtyping import ArrayLike


def ecdf(samples: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Empirical distribution function: sorted values x and P(X ≤ x) = i/n (NaN dropped)."""
    x = np.sort(np.asarray(samples, dtype=np.float64).ravel())
    x = x[np.isfinite(x)]
    return x, np.arange(1, x.size + 1) / x.size


def histogram_density(samples: ArrayLike, bins: int | np.ndarray = 50, range=None) -> tuple[np.ndarray, np.ndarray]:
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


def summarize(samples: ArrayLike, percentiles=(1, 5, 10, 25, 50, 75, 90, 95, 99)) -> dict:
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
