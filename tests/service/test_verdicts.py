"""The service says what the command line says: each run's ``verdict`` is tune's (``tune.verdict_of``) and its
``exit_code`` the one ``tune-yaw`` exits with in the same case (tests/cli/test_exit_codes.py's table, README
"Exit status"), in the run's detail, its result event, the history, and after the service restarted (run.json).

The FakeLink FALCON yaw (paper Table 1), the verification steps scripted as in test_exit_codes.py.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from selfosc_mav.cli_common import EXIT_KEPT, EXIT_OK, EXIT_UNCHANGED
from selfosc_mav.enums import Verdict
from selfosc_mav.results import Verification
from selfosc_mav.service.runs import VERDICT_WORDS, report_verdict, run_summary
from tests.service.conftest import ServiceFactory
from tests.service.sse import read_events


def _script(monkeypatch: pytest.MonkeyPatch, *nise: float) -> None:
    script = list(nise)

    def step(*_args: object, **_kwargs: object) -> Verification:
        value = script.pop(0)
        return Verification(step=0.5, nise=value, passed=value <= 0.05, threshold=0.05, duration_s=8.0)

    monkeypatch.setattr("selfosc_mav.transaction.verify_step_response", step)


@pytest.mark.parametrize(("options", "nise", "verdict", "code", "words"), [
    ({}, (), "tuned", EXIT_OK, "tuned"),  # written and read back
    ({"verify": True}, (0.01,), "tuned", EXIT_OK, "tuned"),
    ({"verify": True}, (0.5, 0.8), "kept_short", EXIT_KEPT, "new gains kept"),  # the previous did worse
    ({"verify": True}, (0.5, 0.2), "unchanged", EXIT_UNCHANGED, "nothing changed (previous gains put back)"),
    ({"verify": True, "revert_on_fail": True}, (0.5,), "unchanged", EXIT_UNCHANGED,
     "nothing changed (previous gains put back)"),
    ({"dry_run": True}, (), "unchanged", EXIT_UNCHANGED, "nothing changed (dry run)"),
    # condition (23) rejects ω0 0.2 for FALCON yaw (paper §4.1): a verdict, not a failure, as on the CLI
    ({"omega0": 0.2}, (), "unchanged", EXIT_UNCHANGED, "nothing changed (design rejected)"),
])
def test_verdict_and_exit_code_are_the_command_lines(
        monkeypatch: pytest.MonkeyPatch, service_factory: ServiceFactory, options: dict[str, Any],
        nise: tuple[float, ...], verdict: str, code: int, words: str) -> None:
    _script(monkeypatch, *nise)
    service = service_factory()
    before = dict(service.link.params)
    started = service.post("/api/runs", {"axis": "yaw", "options": {"arm": True, **options}})
    assert started.status_code == 202, started.text
    run_id = started.json()["id"]
    result = read_events(service.client, f"/api/runs/{run_id}/events")[-1][1]
    assert (result["state"], result["verdict"], result["exit_code"], result["exit"]) == ("done", verdict, code,
                                                                                          words), result
    detail = service.client.get(f"/api/runs/{run_id}").json()
    assert (detail["verdict"], detail["exit_code"], detail["exit"]) == (verdict, code, words)
    assert words in detail["summary"]
    assert (dict(service.link.params) != before) == (code in (EXIT_OK, EXIT_KEPT))  # as the CLI test
    service.client.__exit__(None, None, None)
    again = service_factory()  # a new process reads run.json: the same words
    row = next(r for r in again.client.get("/api/runs").json() if r["id"] == run_id)
    assert (row["verdict"], row["exit_code"], row["exit"]) == (verdict, code, words)


GOLDEN = Path(__file__).resolve().parents[1] / "unit" / "golden"


@pytest.mark.parametrize(("name", "verdict"), [
    ("yaw-falcon.json", Verdict.TUNED),  # written, no verification step
    ("heave-falcon-verify.json", Verdict.KEPT_SHORT),  # written, the step missed, not put back
    ("yaw-falcon-verify.json", Verdict.UNCHANGED),  # the step missed, the previous gains put back
    ("heave-falcon-dry.json", Verdict.UNCHANGED),
    ("yaw-falcon-ardusub47-dry.json", Verdict.UNCHANGED),
    ("result_json.json", None),  # not a tune report: no verdict rather than a guess
])
def test_verdict_of_a_saved_report(name: str, verdict: Verdict | None) -> None:
    """The history's verdict of a report on disk (tests/unit/golden: reports as tune saved them)."""
    report = json.loads((GOLDEN / name).read_text())
    assert report_verdict(report) == verdict
    if verdict is not None:
        assert run_summary(report)[0].startswith(VERDICT_WORDS[verdict])
