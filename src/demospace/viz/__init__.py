"""Pictures of models: latent sweeps and reconstructions (matplotlib, Agg backend)."""

from demospace.viz.sweeps import latent_range, plot_latent_sweeps, plot_reconstructions

__all__ = ["latent_range", "plot_latent_sweeps", "plot_reconstructions"]
