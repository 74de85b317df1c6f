"""Figures 28-29 of the dissertation for one height-test flight, and Table 2 as text."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_height_run(path: Path, t: np.ndarray, est_m: np.ndarray, true_m: np.ndarray, range_m: np.ndarray,
                    accepted: np.ndarray, title: str) -> Path:
    """Figure 28 (estimate, rangefinder, truth over time) above Figure 29 (absolute error over time)."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), dpi=110, sharex=True)
    ax1.plot(t, range_m, ".", ms=1.5, color="tab:gray", label="rangefinder (slant range)")
    ax1.plot(t[~accepted], range_m[~accepted], ".", ms=2.5, color="tab:red", label="rejected: object under the drone")
    ax1.plot(t, true_m, "-", lw=1.2, color="tab:green", label="ground truth")
    ax1.plot(t, est_m, "--", lw=1.2, color="tab:blue", label="estimated height")
    ax1.set_ylabel("height [m]")
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title(title)
    ax2.plot(t, 100 * np.abs(est_m - true_m), "-", lw=0.8, color="tab:blue")
    ax2.set_ylabel("absolute error [cm]")
    ax2.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def table2_text(rows: list[dict]) -> str:
    """Our Table 2 rows beside the dissertation's."""
    head = (
        f"{'test':>4} {'mode':>7} {'plane':>6} {'runs':>4} | {'ground ms':>9} {'sample ms':>9} {'height ms':>9} | "
        f"{'error cm':>13} {'distance cm':>13} {'angle deg':>9} | {'take-off m':>10} {'rejected':>8} | "
        f"{'dissertation: ground s, error cm, distance cm, angle deg'}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        d = r["dissertation"]
        lines.append(
            f"{r['test']:>4} {r['mode']:>7} {r['baseline']:>6} {r['runs']:>4} | {r['time_ground_ms']:>9.3f} "
            f"{r['time_sample_ms']:>9.3f} {r['time_height_ms']:>9.3f} | "
            f"{r['error_cm_mean']:>6.2f} ± {r['error_cm_std']:<4.2f} "
            f"{r['distance_cm_mean']:>6.2f} ± {r['distance_cm_std']:<4.2f} "
            f"{r['angle_deg']:>9.3f} | {r['takeoff_max_error_m']:>10.4f} {r['rejected']:>8d} | "
            f"{d['time_ground_s']}, {d['error_cm']}, ~{d['distance_cm']}, ~{d['angle_deg']}"
        )
    return "\n".join(lines)
