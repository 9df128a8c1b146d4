"""Latent search (dissertation 2.5.3): pick latents whose decoded trajectories meet a goal,
e.g. a start pose tilted 45 degrees off vertical.

    from demospace.search import search_latent, objectives
    trained = ds.load_model("runs/fork_curvvae")
    goal = objectives.start_tilt(45.0, trained.channels)
    result = search_latent(trained, goal, restarts=16, seed=0)
    result.z, result.value, result.trajectory   # latent, degrees^2, (T, D) physical units
"""

from demospace.search import objectives
from demospace.search.latent import SearchError, SearchResult, search_latent

__all__ = ["SearchError", "SearchResult", "objectives", "search_latent"]
