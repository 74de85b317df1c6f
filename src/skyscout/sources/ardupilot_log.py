"""ArduPilot sonar logs: CTUN rows (SonAlt, BarAlt) extracted to ``*_ctun.csv``, as ``RangeSample`` messages.

The files (``../shared/data/ardupilot-logs``, see its README) come from ArduCopter 3.0.1 text dataflash
logs. Columns: ``line`` (in the source log), ``t_est_s`` (interpolated from GPS time; NaN where the log
has none), ``sonar_alt_m`` (CTUN.SonAlt), ``baro_alt_m`` (CTUN.BarAlt), ``gps_rel_alt_m``, ``roll_deg``,
``pitch_deg``, ``yaw_deg``, ``throttle_in``.

What the sonar numbers mean (ArduCopter 3.0 libraries/AP_RangeFinder): the MaxBotix driver clamps every
reading to [min, max] distance (``RangeFinder::read``: ``constrain(temp_dist, min_distance,
max_distance)``), so a reading at the clamp is "nothing within range" or "too close", not a distance:
LV-EZ0 (SONAR_TYPE 1, the brownout log) 15-645 cm, XL-EZ0 (SONAR_TYPE 0, the underpowered log)
20-765 cm. ArduCopter itself trusted only readings up to 60 % of the maximum (SONAR_RELIABLE_DISTANCE_PCT).
We gate at ``max_range_m`` = 4 m like the VL53L1X (roughly that 60 %).

A log without times (the underpowered one) gets t = i / 10 Hz: ArduCopter 3.0 writes CTUN in its 10 Hz
loop (the brownout log's interpolated times have a median spacing of 0.100 s).
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skyscout.errors import InputError
from skyscout.geometry import euler_to_matrix, make_T
from skyscout.height.config import HeightConfig, HeightKalmanConfig
from skyscout.height.estimator import HeightEstimator
from skyscout.messages import PoseEstimate, RangeSample

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("t_est_s", "sonar_alt_m", "baro_alt_m")
ATTITUDE_COLUMNS = ("roll_deg", "pitch_deg", "yaw_deg")
CTUN_RATE_HZ = 10.0


@dataclass(frozen=True)
class CtunLog:
    """The rows of one CTUN extract; arrays are aligned with ``samples``."""

    path: Path
    samples: tuple[RangeSample, ...]
    baro_alt_m: np.ndarray
    attitude_rad: np.ndarray  # (N, 3) roll, pitch, yaw; NaN where the log has no attitude yet
    line: np.ndarray  # row's line number in the source dataflash log
    timed: bool  # False: the file has no times, t = i / CTUN_RATE_HZ
    malformed_rows: int  # counted and skipped


def _float(text: str | None) -> float:
    if text is None:
        raise ValueError("missing field")
    return float(text)  # accepts "nan", "inf"


def read_ctun_csv(
    path: str | Path,
    *,
    min_range_m: float = 0.04,
    max_range_m: float = 4.0,
    rate_hz: float = CTUN_RATE_HZ,
) -> CtunLog:
    """Read a ``*_ctun.csv``; ``InputError`` if it is missing or is not one, malformed rows skipped."""
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            columns = reader.fieldnames or []
            missing = [c for c in REQUIRED_COLUMNS if c not in columns]
            if missing:
                raise InputError(f"{p}: not a CTUN CSV (missing column(s) {', '.join(missing)})")
            rows = list(reader)
    except FileNotFoundError:
        raise InputError(f"ardupilot log not found: {p}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{p}: not a CTUN CSV ({exc})") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a directory, expected a *_ctun.csv file") from None

    t, sonar, baro, att, line = [], [], [], [], []
    malformed = 0
    for k, row in enumerate(rows):
        try:
            if None in row or any(row.get(c) is None for c in REQUIRED_COLUMNS):  # too many / few fields
                raise ValueError("field count")
            vals = (_float(row["t_est_s"]), _float(row["sonar_alt_m"]), _float(row["baro_alt_m"]))
            rpy = tuple(_float(row[c]) if row.get(c) not in (None, "") else math.nan for c in ATTITUDE_COLUMNS)
            ln = int(row["line"]) if row.get("line") else k
        except (ValueError, TypeError):
            malformed += 1
            continue
        t.append(vals[0])
        sonar.append(vals[1])
        baro.append(vals[2])
        att.append(rpy)
        line.append(ln)
    if not sonar:
        raise InputError(f"{p}: no readable CTUN rows ({malformed} malformed)")
    if malformed:
        log.warning("%s: %d malformed rows skipped", p, malformed)
    times = np.array(t)
    timed = bool(np.isfinite(times).any())
    if not timed:
        times = np.arange(len(sonar)) / rate_hz
        log.info("%s: no times in the log, CTUN rows taken at %.0f Hz", p, rate_hz)
    samples = tuple(
        RangeSample(float(ti), float(si), min_range_m=min_range_m, max_range_m=max_range_m)
        for ti, si in zip(times, sonar, strict=True)
    )
    return CtunLog(p, samples, np.array(baro), np.radians(np.array(att)), np.array(line), timed, malformed)


@dataclass
class LogRun:
    """What the height estimator did with one log."""

    path: Path
    readings: int
    accepted: int
    rejected: dict[str, int]  # reason -> count, non-zero reasons only
    malformed_rows: int
    stats: dict[str, int] = field(default_factory=dict)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # times of the estimates
    height_m: np.ndarray = field(default_factory=lambda: np.zeros(0))


def log_height_config() -> HeightConfig:
    """The estimator for a sonar log: no IMU (constant velocity), BarAlt as the odometry's z."""
    return HeightConfig(
        kalman=HeightKalmanConfig(
            process="constant_velocity",
            range_std_m=0.025,  # MaxBotix LV/XL: 1 inch (2.54 cm) resolution
            odometry_std_m=0.3,  # barometer noise on the ground in these logs: -0.26 ... +0.12 m
            cv_accel_psd_m2_s3=2.0,
        ),
    )


def run_height_on_log(source: CtunLog | str | Path, config: HeightConfig | None = None) -> LogRun:
    """Run ``HeightEstimator`` over a CTUN log: BarAlt and CTUN attitude as odometry at x = y = 0.

    The barometer is the log's only altitude independent of the sonar, so the §4.2.2 gate ("point more
    than 0.3 m above the floor plane") here rejects sonar readings that disagree with it.
    """
    ctun = source if isinstance(source, CtunLog) else read_ctun_csv(source)
    est = HeightEstimator(config or log_height_config(), (0.0, 0.0, 0.0))  # SonAlt: the sonar's distance
    ts, hs = [], []
    for sample, baro, rpy in zip(ctun.samples, ctun.baro_alt_m, ctun.attitude_rad, strict=False):
        if math.isfinite(sample.t) and math.isfinite(baro):
            r, pch, y = (0.0 if not math.isfinite(a) else float(a) for a in rpy)
            R = euler_to_matrix(r, pch, y)
            est.update_odometry(PoseEstimate(sample.t, make_T(R, np.array([0.0, 0.0, baro]))))
        e = est.update_range(sample)
        if e is not None:
            ts.append(e.t)
            hs.append(e.height_m)
    stats = est.stats.as_dict()
    rejected = {
        k: v for k, v in stats.items() if v and k not in ("accepted", "carried_by_odometry", "imu_dropped")
    }
    return LogRun(
        ctun.path, len(ctun.samples), est.stats.accepted, rejected, ctun.malformed_rows, stats, np.array(ts),
        np.array(hs),
    )
