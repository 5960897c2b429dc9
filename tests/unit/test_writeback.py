"""writeback on the FakeLink: retried reads ("no answer" is never "no such parameter") and restores retried
until a deadline that say which parameters are in an unknown state."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from selfosc_mav.backup import backup_parameters
from selfosc_mav.errors import ParameterError, ParameterTimeoutError
from selfosc_mav.link.params import values_match
from selfosc_mav.writeback import (
    RestoreIncompleteError,
    read_back,
    read_values,
    restore_backup,
    write_verified,
)
from tests.support.flaky_link import FlakyLink


def test_written_values_compare_as_the_float32_that_travels() -> None:
    assert values_match(float(np.float32(0.1)), 0.1)  # what PARAM_VALUE carries back for 0.1
    assert not values_match(0.1 + 1e-6, 0.1)
    assert not values_match(float("nan"), float("nan"))


def test_a_lost_answer_is_asked_again() -> None:
    link = FlakyLink()
    link.lost_reads["IPD_YAW_KP"] = 2
    assert read_values(link, ["IPD_YAW_KI", "IPD_YAW_KP"], deadline_s=5.0) == {"IPD_YAW_KI": 0.0, "IPD_YAW_KP": 0.0}
    assert link.reads.count("IPD_YAW_KP") == 3  # two lost, the third answered


def test_no_answer_is_reported_as_no_answer() -> None:
    link = FlakyLink()
    link.lost_reads["IPD_YAW_KP"] = 10**6
    with pytest.raises(ParameterTimeoutError, match=r"read-back of IPD_YAW_KP: no answer") as caught:
        read_back(link, {"IPD_YAW_KP": 1.0}, deadline_s=0.5)
    assert "no parameter" not in str(caught.value)


def test_backup_that_cannot_be_read_writes_no_file(tmp_path: Path) -> None:
    link = FlakyLink()
    link.lost_reads["IPD_YAW_KD"] = 10**6
    with pytest.raises(ParameterTimeoutError, match="backup of IPD_YAW_KD: no answer"):
        backup_parameters(link, ["IPD_YAW_KI", "IPD_YAW_KD"], tmp_path, "falcon", "yaw", "ipd", deadline_s=0.5)
    assert list(tmp_path.iterdir()) == []


def test_restore_retries_until_confirmed() -> None:
    link = FlakyLink()
    link.write_param("IPD_YAW_KI", 0.5)
    link.write_param("IPD_YAW_KP", 0.7)
    link.lost_writes["IPD_YAW_KP"] = 2  # two rounds without an echo, the third confirms
    stored = restore_backup(link, {"IPD_YAW_KI": 0.0, "IPD_YAW_KP": 0.0}, deadline_s=10.0)
    assert stored == {"IPD_YAW_KI": 0.0, "IPD_YAW_KP": 0.0}
    assert link.params["IPD_YAW_KI"] == 0.0 and link.params["IPD_YAW_KP"] == 0.0


def test_restore_that_cannot_be_confirmed_names_the_unknown_parameters(tmp_path: Path) -> None:
    link = FlakyLink()
    link.lost_writes["IPD_YAW_KP"] = 10**6
    backup = tmp_path / "backup-falcon-yaw-x.parm"
    with pytest.raises(RestoreIncompleteError) as caught:
        restore_backup(link, {"IPD_YAW_KI": 0.0, "IPD_YAW_KP": 0.25}, deadline_s=0.5, backup_path=backup)
    err = caught.value
    assert err.unknown == {"IPD_YAW_KP": 0.25} and err.restored == ["IPD_YAW_KI"]
    assert f"selfosc-mav restore {backup}" in str(err) and "IPD_YAW_KP (should be 0.25)" in str(err)


def test_failed_write_rolls_back_every_attempted_parameter() -> None:
    link = FlakyLink()
    backup = {"IPD_YAW_KI": 0.0, "IPD_YAW_KP": 0.0, "IPD_YAW_KD": 0.0}
    link.lost_writes["IPD_YAW_KP"] = 1  # applied, echo lost: it must be put back too
    with pytest.raises(ParameterError, match=r"no answer from the vehicle.*restored IPD_YAW_KI, IPD_YAW_KP"):
        write_verified(link, {"IPD_YAW_KI": 1.0, "IPD_YAW_KP": 2.0, "IPD_YAW_KD": 3.0}, backup)
    assert {n: link.params[n] for n in backup} == backup
    assert not any(w.name == "IPD_YAW_KD" for w in link.param_writes)  # never attempted
