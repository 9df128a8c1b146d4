"""Model performance measures (dissertation section 3.5.3): DTW, aligned RMSE
(distortion) and rate in bits."""

from demospace.metrics.aligned_rmse import aligned_rmse, aligned_sq_errors
from demospace.metrics.dtw import STEP_PATTERNS, DTWBatch, dtw_batch, dtw_cost_matrix, dtw_path
from demospace.metrics.rate import kl_nats, rate

__all__ = [
    "STEP_PATTERNS",
    "DTWBatch",
    "aligned_rmse",
    "aligned_sq_errors",
    "dtw_batch",
    "dtw_cost_matrix",
    "dtw_path",
    "kl_nats",
    "rate",
]
