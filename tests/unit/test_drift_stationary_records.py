"""No false drift on stationary records: the firmware's own (ArduSub SITL, no current) by both drift tests.

../shared/ardusub-sitl-traces/companion/ holds 22 relay records of the companion against ArduPilot's SITL
submarine (traces README): no current acts there, but the firmware's loop scatters cycles by up to 36 % of C
(ident/drift.py R2_MIN). Neither the live test (the relay's cycle tracker, which extends and warns) nor the
offline gate of the varying bias (ident/bias.command_drift) may call any of them drifting — with one known
exception of the live test, kept visible here: yaw_default exp 1 (recorded by an older companion that stopped
it by the steady test after 5 cycles) is still in its start-up transient, amplitude spread 35 %, period 30 %,
δ moving 31–33 % of C over 3–5 cycles beyond the 6 σ noise bound (24–33 %). Today's relay would extend that
experiment (the drift holds the stop); whether it then warns depends on cycles that record does not have.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from selfosc_mav.analysis import record_segment
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.ident.bias import command_drift
from selfosc_mav.ident.cycle_tracker import LimitCycleTracker
from selfosc_mav.ident.drift import DriftState
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.ident.segment import prepare_segment

COMPANION = Path(__file__).resolve().parents[2] / ".." / "shared" / "ardusub-sitl-traces" / "companion"
RECORDS = sorted(COMPANION.glob("*/*-exp*.record.json")) if COMPANION.is_dir() else []


@pytest.mark.skipif(not RECORDS, reason=f"the recorded firmware runs are not beside the checkout ({COMPANION})")
def test_the_22_firmware_records_are_stationary_by_both_drift_tests() -> None:
    assert len(RECORDS) == 22  # traces README: the companion folder's runs, two experiments each (some one)
    drifting, offline_drifting = [], []
    for path in RECORDS:
        record = RunRecord.load(path)
        if record.relay_start_index is None or len(record.time_s) - record.relay_start_index < 50:
            continue
        offline = command_drift(prepare_segment(record_segment(record)))
        settings = RelaySettings(hysteresis=record.hysteresis, amplitude=record.relay_amplitude,
                                 offset=record.relay_offset)  # fmt: skip
        tracker = LimitCycleTracker(settings, extend_while_drifting=True)
        for i in range(record.relay_start_index, len(record.time_s)):
            tracker.add(record.time_s[i], record.error[i], record.command[i])
        name = f"{path.parent.name}/{path.name.split('-')[-1]}"
        if offline.state == DriftState.DRIFTING:
            offline_drifting.append(name)
        if tracker.drift_note() is not None:
            drifting.append(name)
    assert offline_drifting == []
    assert drifting == ["yaw_default/exp1.record.json"]  # the start-up transient of the module docstring
