"""`selfosc-mav design`: the paper's stability numbers from the command line, and argument errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from selfosc_mav.cli import main


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert main([*argv, "--json"]) == 0
    out = capsys.readouterr().out
    data = json.loads(out)
    assert isinstance(data, dict)
    return data


def test_falcon_yaw_prints_3_78_lt_17_84(capsys: pytest.CaptureFixture[str]) -> None:
    # Section 4.1, Table 2 row 1, Bessel ω0 = 1.5, condition (23): "3.78 < 17.84".
    argv = ["design", "--alpha", "78.97", "--k-lin", "298.48", "--structure", "linear", "--model", "bessel",
            "--omega0", "1.5"]
    d = _json(capsys, argv)
    s = d["stability"]
    assert isinstance(s, dict)
    assert s["condition"] == "23" and s["stable"] is True
    assert round(s["lhs"], 2) == 3.78 and round(s["rhs"], 2) == 17.84
    assert {"KI", "KP", "KD", "KD_star", "k_nl", "rate_limit", "a1", "a2", "a3"} <= d.keys()
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "condition (23): k_x/alpha = 3.7797 < 17.8411" in text
    assert "verdict: STABLE" in text
    assert "KD      = -10.2931" in text and "warning: K_D" in text  # negative K_D is reported, not hidden


def test_falcon_heave_prints_1_61_lt_9_5153(capsys: pytest.CaptureFixture[str]) -> None:
    # Section 4.1, Table 4 row 1, Bessel ω0 = 0.8, condition (23): "1.61 < 9.5153".
    d = _json(capsys, ["design", "--alpha", "127.79", "--k-lin", "205.75", "--delta", "10", "--structure",
                       "linear", "--omega0", "0.8"])
    s = d["stability"]
    assert isinstance(s, dict)
    assert round(s["lhs"], 2) == 1.61 and round(s["rhs"], 4) == 9.5153 and s["stable"] is True
    assert d["delta_ff"] == 10.0


def test_videoray_prints_rate_limit_13_4(capsys: pytest.CaptureFixture[str]) -> None:
    # Section 4.2, Table 6 row 1, nonlinear, Bessel ω0 = 1.5, condition (27): "|ψ̇| < 13.4".
    d = _json(capsys, ["design", "--alpha", "0.98", "--k-quad", "1.305", "--structure", "nonlinear",
                       "--omega0", "1.5"])
    s = d["stability"]
    assert isinstance(s, dict) and isinstance(d["rate_limit"], float)
    assert s["condition"] == "27" and round(d["rate_limit"], 1) == 13.4
    assert d["k_nl"] == 1.305 and d["KD"] == d["KD_star"]


def test_rejected_design_exits_1_with_the_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--alpha", "1", "--k-lin", "20", "--structure", "linear", "--omega0", "1.5"]) == 1
    out = capsys.readouterr().out
    assert "20.0000 >= 17.8411" in out and "UNSTABLE" in out


@pytest.mark.parametrize(("argv", "named"), [
    (["--alpha", "-80", "--k-lin", "300", "--structure", "linear", "--omega0", "1.5"], "-80"),
    (["--alpha", "80", "--k-lin", "300", "--structure", "linear", "--omega0", "0"], "omega0"),
    (["--alpha", "80", "--k-lin", "300", "--structure", "linear", "--omega0", "1.5", "--model", "cheby"], "'cheby'"),
    (["--alpha", "80", "--k-lin", "-3", "--structure", "linear", "--omega0", "1.5"], "-3"),
    (["--alpha", "eighty", "--k-lin", "300", "--structure", "linear", "--omega0", "1.5"], "'eighty'"),
    (["--alpha", "80", "--structure", "linear", "--omega0", "1.5"], "k_lin"),
    (["--alpha", "80", "--k-lin", "300", "--structure", "cubic", "--omega0", "1.5"], "'cubic'"),
])
def test_bad_arguments_exit_2_naming_the_value(
    capsys: pytest.CaptureFixture[str], argv: list[str], named: str
) -> None:
    assert main(["design", *argv]) == 2
    err = capsys.readouterr().err
    assert named in err


def test_help_documents_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--help"]) == 0
    out = capsys.readouterr().out
    for option in ("--alpha", "--k-lin", "--k-quad", "--delta", "--structure", "--model", "--omega0", "--json"):
        assert option in out
    assert "exit status" in out


def test_python_dash_m_entry_points() -> None:
    for module in ("selfosc_mav.cli", "selfosc_mav"):
        proc = subprocess.run(
            [sys.executable, "-m", module, "design", "--alpha", "0.98", "--k-quad", "1.305", "--structure",
             "nonlinear", "--omega0", "1.5", "--json"],
            capture_output=True, text=True, timeout=30, check=False,
        )
        assert proc.returncode == 0, proc.stderr
        assert round(json.loads(proc.stdout)["rate_limit"], 1) == 13.4
