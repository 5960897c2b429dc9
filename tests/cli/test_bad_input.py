"""Issue 10 item 7: every bad value of every command is refused up front, exit 2, naming the option and the value,
and nothing reaches a vehicle.

Each case points ``--connect`` at a UDP socket the test holds (a vehicle that would have heard the companion's
first HEARTBEAT or request) and also makes ``MavlinkLink.connect`` fail the test if it is reached at all.
"""

from __future__ import annotations

import select
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from selfosc_mav.cli import main
from selfosc_mav.link.mavlink import MavlinkLink

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def vehicle_socket(monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    """A UDP socket on 127.0.0.1 standing for the vehicle; connecting at all fails the test."""

    def no_connect(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"MavlinkLink.connect reached with bad input: {args} {kwargs}")

    monkeypatch.setattr(MavlinkLink, "connect", classmethod(lambda cls, *a, **k: no_connect(*a, **k)))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


def _nothing_arrived(sock: socket.socket, wait_s: float = 0.05) -> bool:
    # MavlinkLink.connect is patched to fail, so a datagram could only come from elsewhere; a short wait suffices
    readable, _, _ = select.select([sock], [], [], wait_s)
    return not readable


def _url(sock: socket.socket) -> str:
    return f"udpout:127.0.0.1:{sock.getsockname()[1]}"


#: (arguments before the command, command and its arguments, text the error must contain). The text is the option
#: as typed and the value as typed; bounds from selfosc_mav/cli_options.py (documented in each option's help).
GLOBAL_CASES = [
    (["--connect-timeout", "nan"], "--connect-timeout nan"),   # issue 10: hung for ever
    (["--connect-timeout", "-1"], "--connect-timeout -1"),
    (["--connect-timeout", "0"], "--connect-timeout 0"),
    (["--connect-timeout", "inf"], "--connect-timeout inf"),
    (["--connect-timeout", "4000"], "--connect-timeout 4000"),  # at most 1 h
    (["--sysid", "-5"], "--sysid -5"),                          # issue 10: passed unchecked
    (["--sysid", "0"], "--sysid 0"),                            # MAVLink system ids are 1..255
    (["--sysid", "256"], "--sysid 256"),
    (["--compid", "-1"], "--compid -1"),                        # component ids 0..255
    (["--compid", "256"], "--compid 256"),
    (["--source-system", "300"], "--source-system 300"),        # issue 10: ended in "no vehicle HEARTBEAT"
    (["--source-system", "0"], "--source-system 0"),
    (["--baud", "0"], "--baud 0"),
    (["--baud", "-9600"], "--baud -9600"),
    (["--sysid", "one"], "argument --sysid: invalid int value: 'one'"),
    (["--connect-timeout", "soon"], "argument --connect-timeout: invalid float value: 'soon'"),
]


@pytest.mark.parametrize(("before", "named"), GLOBAL_CASES)
@pytest.mark.parametrize("command", [["tune-yaw"], ["tune-depth"], ["restore", "x.parm"], ["analyze", "x.json"],
                                     ["design", "--alpha", "80", "--k-lin", "300", "--structure", "linear",
                                      "--omega0", "1.5"]])
def test_global_option_refused_before_connecting(vehicle_socket: socket.socket, capsys: pytest.CaptureFixture[str],
                                                 before: list[str], named: str, command: list[str]) -> None:
    code = main(["--connect", _url(vehicle_socket), "--profile", "falcon", *before, *command])
    err = capsys.readouterr().err
    assert code == 2, err
    assert named in err
    assert "Traceback" not in err
    assert _nothing_arrived(vehicle_socket)


COMMAND_CASES = [
    # tune-yaw (falcon: yaw.max_excursion_deg 120, params/vehicles/falcon.toml)
    (["tune-yaw", "--verify-step", "1000"], "--verify-step 1000"),  # issue 10: passed unchecked
    (["tune-yaw", "--verify-step", "inf"], "--verify-step inf"),
    (["tune-yaw", "--verify-step", "nan"], "--verify-step nan"),
    (["tune-yaw", "--verify-step", "-5"], "--verify-step -5"),
    (["tune-yaw", "--verify-step", "0"], "--verify-step 0"),
    (["tune-yaw", "--verify-step", "120"], "--verify-step 120"),    # = max_excursion_deg: must stay below
    (["tune-yaw", "--nise-threshold", "nan"], "--nise-threshold nan"),
    (["tune-yaw", "--nise-threshold", "-1"], "--nise-threshold -1"),
    (["tune-yaw", "--nise-threshold", "0"], "--nise-threshold 0"),
    (["tune-yaw", "--nise-threshold", "11"], "--nise-threshold 11"),  # (0, 10]
    (["tune-yaw", "--extra-delay-ms", "nan"], "--extra-delay-ms nan"),
    (["tune-yaw", "--extra-delay-ms", "-5000"], "--extra-delay-ms -5000"),
    (["tune-yaw", "--extra-delay-ms", "5000"], "--extra-delay-ms 5000"),  # [0, 2000] ms
    (["tune-yaw", "--omega0", "inf"], "--omega0 inf"),  # issue 10: refused only after both experiments
    (["tune-yaw", "--omega0", "nan"], "--omega0 nan"),
    (["tune-yaw", "--omega0", "0"], "--omega0 0"),
    (["tune-yaw", "--omega0", "-1.5"], "--omega0 -1.5"),
    (["tune-yaw", "--omega0", "1000"], "--omega0 1000"),  # (0, 100] rad/s
    (["tune-yaw", "--telemetry-rate", "0"], "--telemetry-rate 0"),
    (["tune-yaw", "--telemetry-rate", "nan"], "--telemetry-rate nan"),
    (["tune-yaw", "--telemetry-rate", "5000"], "--telemetry-rate 5000"),  # [1, 1000] Hz
    (["tune-yaw", "--dialect", "px4"], "argument --dialect: invalid choice: 'px4'"),
    (["tune-yaw", "--structure", "cubic"], "argument --structure: invalid choice: 'cubic'"),
    (["tune-yaw", "--estimator", "ls"], "argument --estimator: invalid choice: 'ls'"),
    (["tune-yaw", "--model-function", "cheby"], "argument --model-function: invalid choice: 'cheby'"),
    (["tune-yaw", "--verify-step", "big"], "argument --verify-step: invalid float value: 'big'"),
    # tune-depth (falcon: heave.min_depth_m 1, max_depth_m 30, setpoint_depth_m 5)
    (["tune-depth", "--verify-step", "40"], "--verify-step 40"),  # issue 10: took the vehicle to 70.6 m
    (["tune-depth", "--verify-step", "29"], "--verify-step 29"),  # = the envelope's width: cannot fit
    (["tune-depth", "--verify-step", "26"], "--verify-step 26"),  # fits the width, not from the 5 m setpoint
    (["tune-depth", "--verify-step", "-1"], "--verify-step -1"),
    (["tune-depth", "--nise-threshold", "inf"], "--nise-threshold inf"),
    (["tune-depth", "--extra-delay-ms", "-1"], "--extra-delay-ms -1"),
    # analyze (records need not exist: values are checked first)
    (["analyze", "r.json", "--omega0", "inf"], "--omega0 inf"),
    (["analyze", "r.json", "--extra-delay-ms", "nan"], "--extra-delay-ms nan"),
    (["analyze", "r.json", "--structure", "cubic"], "argument --structure: invalid choice: 'cubic'"),
    (["analyze", "a", "b", "c", "d", "e"], "RECORD a b c d e"),  # one to four records
    # restore
    (["restore", "x.parm", "--param-timeout", "nan"], "--param-timeout nan"),
    (["restore", "x.parm", "--param-timeout", "0"], "--param-timeout 0"),
    # design
    (["design", "--alpha", "-1", "--k-lin", "3", "--structure", "linear", "--omega0", "1.5"], "--alpha -1"),
    (["design", "--alpha", "nan", "--k-lin", "3", "--structure", "linear", "--omega0", "1.5"],
     "argument --alpha: not a finite number: 'nan'"),
    (["design", "--alpha", "80", "--k-lin", "-3", "--structure", "linear", "--omega0", "1.5"], "--k-lin -3"),
    (["design", "--alpha", "80", "--k-quad", "0", "--structure", "nonlinear", "--omega0", "1.5"], "--k-quad 0"),
    (["design", "--alpha", "80", "--k-lin", "3", "--structure", "linear", "--omega0", "200"], "--omega0 200"),
    (["design", "--alpha", "80", "--k-lin", "3", "--structure", "linear", "--omega0", "1", "--p-k", "1"], "--p-k 1"),
    (["design", "--alpha", "80", "--k-lin", "3", "--structure", "linear", "--omega0", "1", "--p-alpha", "-0.1"],
     "--p-alpha -0.1"),
    (["design", "--alpha", "80", "--structure", "affine", "--k-lin", "3", "--omega0", "1"], "--k-quad is required"),
    (["design", "--alpha", "80", "--k-lin", "3", "--structure", "linear", "--omega0", "1", "--model", "cheby"],
     "argument --model: invalid choice: 'cheby'"),
]


@pytest.mark.parametrize(("argv", "named"), COMMAND_CASES)
def test_command_option_refused_before_connecting(vehicle_socket: socket.socket, capsys: pytest.CaptureFixture[str],
                                                  argv: list[str], named: str) -> None:
    code = main(["--connect", _url(vehicle_socket), "--profile", "falcon", *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert named in err
    assert "Traceback" not in err
    assert _nothing_arrived(vehicle_socket)


def test_several_bad_values_are_all_named(vehicle_socket: socket.socket, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["--connect", _url(vehicle_socket), "--sysid", "-5", "--connect-timeout", "nan", "tune-yaw",
                 "--omega0", "inf"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--sysid -5" in err and "--connect-timeout nan" in err and "--omega0 inf" in err


def test_default_verify_step_outside_a_tight_envelope(vehicle_socket: socket.socket, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    # --verify with the default 30° step (selfosc_mav.verify.default_step) on a profile allowing 20°
    profile = tmp_path / "tight.toml"
    profile.write_text((ROOT / "params/vehicles/falcon.toml").read_text().replace("max_excursion_deg = 120.0",
                                                                                  "max_excursion_deg = 25.0"))
    code = main(["--connect", _url(vehicle_socket), "--profile", str(profile), "tune-yaw", "--verify"])
    err = capsys.readouterr().err
    assert code == 2
    assert "the default --verify-step 30" in err and "yaw.max_excursion_deg 25" in err
    assert _nothing_arrived(vehicle_socket)


def test_bad_profile_value_refused_before_connecting(vehicle_socket: socket.socket, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    profile = tmp_path / "forever.toml"
    profile.write_text((ROOT / "params/vehicles/falcon.toml").read_text().replace("max_duration_s = 120.0",
                                                                                  "max_duration_s = inf"))
    code = main(["--connect", _url(vehicle_socket), "--profile", str(profile), "tune-depth"])
    err = capsys.readouterr().err
    assert code == 2
    assert "forever.toml" in err and "heave.max_duration_s" in err and "inf" in err
    assert _nothing_arrived(vehicle_socket)


def test_abbreviated_options_are_refused(vehicle_socket: socket.socket, capsys: pytest.CaptureFixture[str]) -> None:
    # "--signing-key SECRET" must not be taken as --signing-key-file (and print the secret as a file name)
    code = main(["--connect", _url(vehicle_socket), "--signing-key", "0123abcd", "tune-yaw"])
    err = capsys.readouterr().err
    assert code == 2
    assert "invalid choice: '0123abcd'" in err  # taken as the command, not as a key file's name
    assert _nothing_arrived(vehicle_socket)


@pytest.mark.parametrize(("argv", "profile"), [
    (["--profile", "falcon", "tune-yaw"], "falcon"),
    (["tune-yaw", "--profile", "videoray"], "videoray"),
    (["--profile", "falcon", "tune-yaw", "--profile", "videoray"], "videoray"),  # after the command wins
    (["tune-depth", "--profile", "falcon"], "falcon"),
    (["analyze", "r.json", "--profile", "videoray"], "videoray"),
    (["tune-yaw"], "bluerov2_heavy"),
])
def test_profile_before_or_after_the_command(argv: list[str], profile: str) -> None:
    from selfosc_mav.cli import build_parser

    assert build_parser().parse_args(argv).profile == profile


def test_profile_after_the_command_is_used(vehicle_socket: socket.socket, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "after.toml"
    bad.write_text("name = 'x'\n")
    code = main(["--connect", _url(vehicle_socket), "--profile", "falcon", "tune-yaw", "--profile", str(bad)])
    assert code == 2
    assert "after.toml" in capsys.readouterr().err
