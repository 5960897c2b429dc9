"""Golden reports: the JSON report and the human summary of fixed FakeLink runs, pinned.

The FakeLink runs in lock-step and is deterministic, so the same run gives the same report: a change of the
report's keys or values (beyond 1e-6 relative or 1e-9 absolute) is a change of behaviour, not of layout.
Not tighter: the output-error fits are iterative (least_squares, stopping at xtol = ftol = 1e-10) and their last
digits follow the CPU's BLAS kernels: on an AMD EPYC host a FALCON heave fit's delay came out 2.7e-8 relative off
the golden made on another machine, and a drag term that is nearly zero (k_x 1.7e-5) 2.2e-11 absolute. Volatile
values (the start time, the output folder, the time stamp in file names) are normalised before the comparison; the order
of an object's keys is not compared (JSON objects are unordered).
Regenerate with ``SELFOSC_REGEN_GOLDEN=1 pytest tests/unit/test_report_golden.py`` only for an intended change
(and say in README.md what changed).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import pytest

from selfosc_mav.cli import main
from selfosc_mav.config import load_profile
from selfosc_mav.report import human_summary
from selfosc_mav.tune import TuneOptions, tune
from tests.support.fake_link import FakeLink, FakePlant
from tests.unit.test_tune_pipeline import falcon_link

GOLDEN = Path(__file__).parent / "golden"
REGENERATE = os.environ.get("SELFOSC_REGEN_GOLDEN") == "1"
_STAMP = re.compile(r"\d{8}T\d{6}Z")
GOLDEN_REL_TOL = 1e-6  # iterative fits' last digits vary with the CPU (module docstring)
GOLDEN_ABS_TOL = 1e-9  # the same for a fitted term that is nearly zero


def _normalise_text(text: str, out: Path) -> str:
    return _STAMP.sub("<stamp>", text.replace(str(out), "<out>"))


def _normalise(report: dict[str, Any], out: Path) -> dict[str, Any]:
    report = json.loads(_normalise_text(json.dumps(report), out))
    report["started_utc"] = "<started>"
    return report


def _assert_same(actual: Any, expected: Any, where: str = "report") -> None:
    if isinstance(expected, dict):
        assert isinstance(actual, dict), where
        # the same keys; their order is not part of the report (pydantic puts computed fields last)
        assert sorted(actual) == sorted(expected), f"{where}: keys differ"
        for key in expected:
            _assert_same(actual[key], expected[key], f"{where}.{key}")
    elif isinstance(expected, list):
        assert isinstance(actual, list) and len(actual) == len(expected), f"{where}: length differs"
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            _assert_same(a, e, f"{where}[{i}]")
    elif isinstance(expected, float) and not isinstance(actual, bool) and isinstance(actual, int | float):
        same = math.isclose(actual, expected, rel_tol=GOLDEN_REL_TOL, abs_tol=GOLDEN_ABS_TOL)
        assert same, f"{where}: {actual!r} != {expected!r}"
    else:
        assert actual == expected and type(actual) is type(expected), f"{where}: {actual!r} != {expected!r}"


def _check(name: str, report: dict[str, Any], summary: str, out: Path) -> None:
    report = _normalise(report, out)
    summary = _normalise_text(summary, out)
    json_path, text_path = GOLDEN / f"{name}.json", GOLDEN / f"{name}.summary.txt"
    if REGENERATE:
        GOLDEN.mkdir(exist_ok=True)
        json_path.write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n")
        text_path.write_text(summary + "\n")
    _assert_same(report, json.loads(json_path.read_text()))
    assert summary + "\n" == text_path.read_text()


CASES = {
    "yaw-falcon": dict(axis="yaw"),
    "yaw-falcon-verify": dict(axis="yaw", verify=True),
    "yaw-falcon-ardusub47-dry": dict(axis="yaw", dry_run=True, dialect="ardusub-4.7"),
    "heave-falcon-dry": dict(axis="heave", dry_run=True),
    "heave-falcon-verify": dict(axis="heave", verify=True),
    "heave-falcon-df-dry": dict(axis="heave", dry_run=True, estimator="df"),
}


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.timeout(600)  # the ArduSub case designs and simulates the cascade for five ω0 candidates
def test_tune_report_is_unchanged(name: str, tmp_path: Path) -> None:
    outcome = tune(falcon_link(), load_profile("falcon"), TuneOptions(out_dir=tmp_path, **CASES[name]))  # type: ignore[arg-type]
    saved = json.loads(outcome.report_path.read_text())
    assert saved == json.loads(outcome.report.model_dump_json())
    _check(name, saved, human_summary(outcome.report), tmp_path)


def test_nonlinear_report_is_unchanged(tmp_path: Path) -> None:
    # VideoRay, paper Table 5: the nonlinear structure, a rate limit, an affine refinement.
    link = FakeLink(yaw=FakePlant(alpha=1.018, k_lin=0.0, k_quad=1.257, full_scale=2.0), sample_rate_hz=200.0,
                    armed=True)
    outcome = tune(link, load_profile("videoray"), TuneOptions(axis="yaw", out_dir=tmp_path, dry_run=True))
    _check("yaw-videoray-dry", json.loads(outcome.report_path.read_text()), human_summary(outcome.report), tmp_path)


def test_analyze_report_is_unchanged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    live = tmp_path / "live"
    outcome = tune(falcon_link(), load_profile("falcon"), TuneOptions(axis="heave", out_dir=live, dry_run=True))
    out = tmp_path / "offline.json"
    assert main(["--profile", "falcon", "analyze", *map(str, outcome.records), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    summary = printed.split("JSON report:")[0].rstrip("\n")
    _check("analyze-heave-falcon", json.loads(out.read_text()), summary, tmp_path)
