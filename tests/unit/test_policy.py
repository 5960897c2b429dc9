"""The identification policy: one ordered list of rules, each decision with its reason; pure."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from selfosc_mav.analysis import AnalyzedExperiment, analyze_record
from selfosc_mav.config import load_profile
from selfosc_mav.enums import Estimator, Structure
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.policy import RULES, identify
from selfosc_mav.results import Rule
from selfosc_mav.tune import TuneOptions, tune
from tests.unit.test_tune_pipeline import falcon_link

ORDER = [Rule.PRIMARY_EXPERIMENT, Rule.ACTUATOR, Rule.PAPER_RULE, Rule.USER_STRUCTURE, Rule.REFINED_EVIDENCE,
         Rule.NO_QUADRATIC_DRAG, Rule.ESTIMATOR, Rule.REFINED_SANITY, Rule.NEGATIVE_DRAG_CLAMP]


@pytest.fixture(scope="module")
def heave(tmp_path_factory: pytest.TempPathFactory) -> list[AnalyzedExperiment]:
    """The two FALCON heave experiments (paper Table 3 plant on the FakeLink), analysed."""
    out = tmp_path_factory.mktemp("heave")
    profile = load_profile("falcon")
    outcome = tune(falcon_link(), profile, TuneOptions(axis="heave", out_dir=out, dry_run=True))
    return [analyze_record(RunRecord.load(p), profile.heave, p) for p in outcome.records]


def test_every_rule_decides_in_order_and_the_notes_are_its_decisions(heave: list[AnalyzedExperiment]) -> None:
    ident = identify(heave)
    assert len(RULES) == len(ORDER)
    assert [d.rule for d in ident.decisions] == ORDER
    assert all(d.reason for d in ident.decisions)
    assert ident.notes == [d.note for d in ident.decisions if d.note is not None]
    by_rule = {d.rule: d for d in ident.decisions}
    # Paper §4.1 heave: the two-experiment rule says linear; the refined residuals show the affine plant.
    assert by_rule[Rule.PAPER_RULE].outcome == Structure.LINEAR
    assert by_rule[Rule.REFINED_EVIDENCE].outcome == Structure.AFFINE and by_rule[Rule.REFINED_EVIDENCE].note
    assert ident.structure is Structure.AFFINE and ident.estimator is Estimator.REFINED
    assert ident.model_choice.paper_choice == Structure.LINEAR


def test_the_user_and_the_describing_function_keep_the_refined_evidence_out(
        heave: list[AnalyzedExperiment]) -> None:
    forced = identify(heave, structure="linear")
    user = next(d for d in forced.decisions if d.rule is Rule.USER_STRUCTURE)
    assert user.outcome == Structure.LINEAR and user.note == "model structure set to linear by the user"
    assert forced.structure is Structure.LINEAR
    df = identify(heave, estimator=Estimator.DF)
    assert df.structure is Structure.LINEAR and df.estimator is Estimator.DF  # the paper's choice stays
    assert df.identified == df.identified_df


def test_the_policy_is_pure() -> None:
    source = Path(__file__).resolve().parents[2] / "selfosc_mav" / "policy.py"
    imported: list[str] = []
    for node in ast.walk(ast.parse(source.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            imported += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.append(node.module)
    forbidden = ("time", "datetime", "pathlib", "os", "selfosc_mav.link", "selfosc_mav.experiment",
                 "selfosc_mav.files", "selfosc_mav.tune", "selfosc_mav.transaction", "selfosc_mav.report")
    assert [n for n in imported if n in forbidden or n.startswith(tuple(f + "." for f in forbidden))] == []
