"""tune-yaw's exit codes tell apart "tuned and verified" (0), "new gains kept, better than the old but short of the
threshold" (3) and "nothing changed" (4: dry run, rejected design, previous gains put back) (issue 13); the CLI
runs for real on a FakeLink (FALCON yaw, paper Table 1), the closed-loop steps scripted (the fake has no hold)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from selfosc_mav.cli import main
from selfosc_mav.cli_common import EXIT_KEPT, EXIT_OK, EXIT_UNCHANGED
from selfosc_mav.results import Verification
from tests.support.fake_link import FakeLink, FakePlant


def _fake_vehicle(monkeypatch: pytest.MonkeyPatch, *nise: float) -> FakeLink:
    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                    armed=True)

    @contextmanager
    def vehicle(_args: Any) -> Iterator[FakeLink]:
        yield link

    script = list(nise)

    def step(*_args: object, **_kwargs: object) -> Verification:
        value = script.pop(0)
        return Verification(step=0.5, nise=value, passed=value <= 0.05, threshold=0.05, duration_s=8.0)

    monkeypatch.setattr("selfosc_mav.cli_tune.vehicle", vehicle)
    monkeypatch.setattr("selfosc_mav.transaction.verify_step_response", step)
    return link


def _tune(tmp_path: Path, *extra: str) -> int:
    return main(["--connect", "udpout:127.0.0.1:9", "--profile", "falcon", "tune-yaw", "--quiet", "--out",
                 str(tmp_path), *extra])


@pytest.mark.parametrize(("extra", "nise", "code"), [
    ((), (), EXIT_OK),  # written and read back
    (("--verify",), (0.01,), EXIT_OK),  # and verified
    (("--verify",), (0.5, 0.8), EXIT_KEPT),  # missed, but the previous gains did worse: kept
    (("--verify",), (0.5, 0.2), EXIT_UNCHANGED),  # missed, the previous gains did better: put back
    (("--verify", "--revert-on-fail"), (0.5,), EXIT_UNCHANGED),  # missed: put back at once
    (("--dry-run",), (), EXIT_UNCHANGED),
    (("--omega0", "0.2"), (), EXIT_UNCHANGED),  # condition (23) rejects ω0 0.2 for FALCON yaw (paper §4.1)
])
def test_tune_exit_codes(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                         extra: tuple[str, ...], nise: tuple[float, ...], code: int) -> None:
    link = _fake_vehicle(monkeypatch, *nise)
    before = dict(link.params)
    assert _tune(tmp_path, *extra) == code, capsys.readouterr().err
    changed = dict(link.params) != before
    assert changed == (code in (EXIT_OK, EXIT_KEPT))


def test_the_exit_codes_are_in_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune-depth", "--help"]) == 0
    text = capsys.readouterr().out
    for line in ("0  tuned", "3  new gains kept", "4  nothing changed on the vehicle", "130 interrupted"):
        assert line in text
