"""ArduPilot CTUN sonar logs: reading real files, rejecting their out-of-range readings, refusing garbage."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from skyscout.errors import InputError
from skyscout.sources.ardupilot_log import read_ctun_csv, run_height_on_log

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
LOGS = DATA / "ardupilot-logs"
BROWNOUT = LOGS / "ardupilot_tradheli_brownout_ctun.csv"
UNDERPOWERED = LOGS / "ardupilot_underpowered_ctun.csv"

needs_data = pytest.mark.skipif(
    not (BROWNOUT.exists() and UNDERPOWERED.exists()),
    reason=f"real ArduPilot logs not found under {LOGS} (the shared data folder beside the repository)",
)

HEADER = "line,t_est_s,sonar_alt_m,baro_alt_m,gps_rel_alt_m,roll_deg,pitch_deg,yaw_deg,throttle_in\n"


@needs_data
def test_reads_the_real_brownout_log() -> None:
    log = read_ctun_csv(BROWNOUT)
    assert len(log.samples) == 1234 and log.malformed_rows == 0 and log.timed
    first = log.samples[0]
    assert first.range_m == pytest.approx(0.27) and first.t == pytest.approx(2.0667, abs=1e-3)
    assert log.baro_alt_m.max() == pytest.approx(52.95)
    assert int(log.line[0]) == 348
    assert max(s.range_m for s in log.samples) == pytest.approx(6.4)  # the LV-EZ0's clamp (645 cm)


@needs_data
def test_brownout_log_out_of_range_readings_are_rejected() -> None:
    run = run_height_on_log(BROWNOUT)
    assert run.readings == 1234
    assert run.rejected["beyond_max_range"] == 306  # SonAlt > 4 m: no echo while the heli is at up to 53 m
    assert run.rejected["bad_time"] == 1  # the last row has no time
    # sonar readings within range but far below the barometer's height: not the floor (§4.2.2 gate)
    assert run.rejected["rejected_above_plane"] > 150
    assert run.accepted + sum(run.rejected.values()) == run.readings
    assert run.accepted > 500


@needs_data
def test_untimed_underpowered_log_is_read_at_the_ctun_rate() -> None:
    log = read_ctun_csv(UNDERPOWERED)
    assert not log.timed and len(log.samples) == 4302
    assert log.samples[10].t == pytest.approx(1.0)  # 10 Hz
    run = run_height_on_log(log)
    assert run.rejected["beyond_max_range"] == 313  # 7.65 m = the XL-EZ0's clamp (765 cm), and others > 4 m
    assert "time_backwards" not in run.rejected and "bad_time" not in run.rejected
    assert run.accepted + sum(run.rejected.values()) == run.readings


def test_malformed_rows_are_counted_and_skipped(tmp_path: Path) -> None:
    f = tmp_path / "x_ctun.csv"
    f.write_text(
        HEADER
        + "10,1.0,0.50,0.10,0.1,0.0,0.0,0.0,300\n"
        + "11,1.1,abc,0.10,0.1,0.0,0.0,0.0,300\n"  # not a number
        + "12,1.2,0.52\n"  # too few fields
        + "13,1.3,0.53,0.12,0.1,0.0,0.0,0.0,300,extra\n"  # too many
        + "14,1.4,nan,0.12,0.1,nan,nan,nan,300\n"  # readable: a NaN reading for the estimator to count
        + "15,1.5,0.55,0.13,0.1,1.0,2.0,90.0,300\n"
    )
    log = read_ctun_csv(f)
    assert log.malformed_rows == 3 and len(log.samples) == 3
    assert math.isnan(log.samples[1].range_m)
    run = run_height_on_log(log)
    assert run.rejected == {"nan": 1} and run.accepted == 2


def test_garbage_and_missing_files_give_one_clear_input_error(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage_ctun.csv"
    garbage.write_text("hello,world\n1,2\n3,4\n")
    with pytest.raises(InputError, match="not a CTUN CSV") as exc:
        read_ctun_csv(garbage)
    assert "\n" not in str(exc.value)
    binary = tmp_path / "binary_ctun.csv"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError):
        read_ctun_csv(binary)
    with pytest.raises(InputError, match="not found"):
        read_ctun_csv(tmp_path / "missing_ctun.csv")
    empty = tmp_path / "empty_ctun.csv"
    empty.write_text(HEADER)
    with pytest.raises(InputError, match="no readable CTUN rows"):
        read_ctun_csv(empty)
    with pytest.raises(InputError):
        run_height_on_log(tmp_path)
