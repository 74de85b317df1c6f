"""Trajectory metrics: ATE, RPE, per-axis RMSE (the dissertation's Table 4), tracked ratio."""

from skyscout.metrics.trajectory import (
    TrajectoryMetrics,
    ate,
    evaluate,
    read_tum,
    rpe,
    tracked_ratio,
    umeyama_se3,
    write_tum,
)

__all__ = ["TrajectoryMetrics", "ate", "evaluate", "read_tum", "rpe", "tracked_ratio", "umeyama_se3", "write_tum"]
