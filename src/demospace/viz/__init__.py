"""Pictures of models: latent sweeps and reconstructions (matplotlib, Agg backend)."""

from demospace.viz.sweeps import latent_range, plot_latent_sweeps, plot_reconstructions
from demospace.viz.timing import plot_interpolation, plot_warps

__all__ = ["latent_range", "plot_interpolation", "plot_latent_sweeps", "plot_reconstructions", "plot_warps"]
