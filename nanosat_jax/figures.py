"""The article's figures 1–3 (and a lifetime figure) from study results, with matplotlib.

Each function takes plain arrays (SI units; β̄ in m²/kg, heights in m, times in s) and returns a
`matplotlib.figure.Figure`; nothing is shown or saved here.
"""

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from jaxtyping import ArrayLike, Float

from . import statistics

__all__ = [
    "alpha_max_distribution",
    "beta_by_height",
    "beta_by_sigma",
    "lifetime",
    "mean_beta_vs_height",
    "validity_map",
]

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _axes(ncols=2, width=11.0):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(width, 4.0))
    for ax in np.atleast_1d(axes):
        ax.grid(alpha=0.3)
    return fig, axes


def _cdf_and_density(ax_cdf, ax_pdf, samples, label):
    x, p = statistics.ecdf(samples)
    ax_cdf.step(x, p, where="post", label=label)
    grid = np.linspace(x[0], x[-1], 400) if x[-1] > x[0] else np.array([x[0]])
    if x.size > 1 and x[-1] > x[0]:
        ax_pdf.plot(grid, statistics.kde_density(samples, grid), label=label)


def beta_by_sigma(beta_bar: dict, altitude_km: float = 380.0) -> "Figure":
    """Figure 1: distribution (CDF) and density of β̄ for several rate σ (dict label → samples)."""
    fig, (a1, a2) = _axes()
    for label, samples in beta_bar.items():
        _cdf_and_density(a1, a2, np.asarray(samples), label)
    a1.set(xlabel="β̄, m²/kg", ylabel="F(β̄)", title=f"Fig. 1: distribution of β̄ at {altitude_km:g} km")
    a2.set(xlabel="β̄, m²/kg", ylabel="density, kg/m²", title="density (Gaussian KDE)")
    a1.legend(fontsize=8)
    fig.tight_layout()
    return fig


def beta_by_height(
    heights: Float[ArrayLike, " h"], beta_bar: Float[ArrayLike, "n h"], report_heights: Sequence[float]
) -> "Figure":
    """Figure 2: distribution of β̄ at several heights of the descent (beta_bar: (n, len(heights)))."""
    fig, (a1, a2) = _axes()
    heights = np.asarray(heights)
    for h in report_heights:
        i = int(np.argmin(np.abs(heights - h)))
        _cdf_and_density(a1, a2, np.asarray(beta_bar)[:, i], f"H = {heights[i] / 1e3:g} km")
    a1.set(xlabel="β̄, m²/kg", ylabel="F(β̄)", title="Fig. 2: β̄ during descent")
    a2.set(xlabel="β̄, m²/kg", ylabel="density, kg/m²", title="density (Gaussian KDE)")
    a1.legend(fontsize=8)
    fig.tight_layout()
    return fig


def mean_beta_vs_height(heights: Float[ArrayLike, " h"], mean_beta: dict) -> "Figure":
    """Figure 3: E[β̄] against height for several σ (dict label → mean over samples per height)."""
    fig, ax = _axes(1, 6.0)
    for label, values in mean_beta.items():
        ax.plot(np.asarray(heights) / 1e3, np.asarray(values), label=label)
    ax.set(xlabel="height H, km", ylabel="E[β̄], m²/kg", title="Fig. 3: mean β̄ during descent")
    ax.invert_xaxis()
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def lifetime(lifetimes: dict, H_end_km: float) -> "Figure":
    """Distribution of the time (days) to descend to H_end (dict label → samples in s)."""
    fig, (a1, a2) = _axes()
    for label, samples in lifetimes.items():
        _cdf_and_density(a1, a2, np.asarray(samples) / 86400.0, label)
    a1.set(xlabel="days", ylabel="F", title=f"time to descend to {H_end_km:g} km")
    a2.set(xlabel="days", ylabel="density, 1/day", title="density (Gaussian KDE)")
    a1.legend(fontsize=8)
    fig.tight_layout()
    return fig


def alpha_max_distribution(
    alpha_max: dict, planar: tuple[Float[ArrayLike, " k"], Float[ArrayLike, " k"]] | None = None
) -> "Figure":
    """CDF and density of α_max (deg) per label; ``planar`` = (α grid deg, CDF) to overlay."""
    fig, (a1, a2) = _axes()
    for label, samples in alpha_max.items():
        _cdf_and_density(a1, a2, np.rad2deg(np.asarray(samples)), label)
    if planar is not None:
        a1.plot(*planar, "k--", lw=1, label="planar Rayleigh law")
    a1.set(xlabel="α_max, deg", ylabel="F(α_max)", title="distribution of α_max")
    a2.set(xlabel="α_max, deg", ylabel="density, 1/deg", title="density (Gaussian KDE)")
    a1.legend(fontsize=8)
    fig.tight_layout()
    return fig


def validity_map(table: list[dict], tolerance_deg: float = 1.0, min_ratio: float | None = None) -> "Figure":
    """The closed form against the full model: Δmean, Δp90 of α_max (deg) and the KS distance
    against |a|/n², one line per rate σ (`validity.ValidityMap.table`)."""
    fig, (ax_delta, ax_ks) = _axes(2)
    sigmas = sorted({p["sigma_deg_s"] for p in table})
    for i, sigma in enumerate(sigmas):
        rows = sorted((p for p in table if p["sigma_deg_s"] == sigma), key=lambda p: p["ratio"])
        r = [p["ratio"] for p in rows]
        color = f"C{i}"
        ax_delta.plot(r, [abs(p["delta_p90_deg"]) for p in rows], "o-", color=color, label=f"|Δp90|, σ = {sigma:g}°/s")
        ax_delta.plot(r, [abs(p["delta_mean_deg"]) for p in rows], "s--", color=color, alpha=0.6, label=f"|Δmean|, σ = {sigma:g}°/s")
        ax_ks.plot(r, [p["ks"] for p in rows], "o-", color=color, label=f"σ = {sigma:g}°/s")
    ax_delta.axhline(tolerance_deg, color="k", lw=0.8, ls=":", label=f"{tolerance_deg:g}° tolerance")
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    for ax in (ax_delta, ax_ks):
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        if min_ratio is not None:
            ax.axvline(min_ratio, color="k", lw=0.8)
        ax.set_xlabel("|a|/n²  (aerodynamic stiffness over orbital rate²)")
    ax_delta.set_yscale("log")
    ax_delta.set(ylabel="full model − closed form, deg", title="α_max: closed form vs full model")
    ax_ks.set(ylabel="KS distance of the α_max distributions", title="same draws, both models")
    ax_delta.legend(fontsize=7, ncol=2)
    ax_ks.legend(fontsize=8)
    fig.tight_layout()
    return fig
