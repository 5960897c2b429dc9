"""MAVLink signing on the command line (issue 10 item 8, CLI side): the key comes from --signing-key-file or the
environment, never from the command line; a bad key file is bad input (exit 2, naming it, before connecting);
the key itself is never printed.

The key loader and the signing link are the link layer's (selfosc_mav.link.signing.load_signing_key,
MavlinkLink(signing_key=...)).
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from selfosc_mav.cli import main
from selfosc_mav.link.mavlink import MavlinkLink

SECRET_HEX = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"  # 32 bytes


class ConnectCalled(Exception):
    pass


@pytest.fixture
def connect_calls(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[dict[str, Any]]]:
    """MavlinkLink.connect recorded and stopped (no vehicle needed)."""
    calls: list[dict[str, Any]] = []

    def fake(cls: type, connection: str, **kwargs: Any) -> None:
        calls.append({"connection": connection, **kwargs})
        raise ConnectCalled

    monkeypatch.setattr(MavlinkLink, "connect", classmethod(fake))
    for name in ("SELFOSC_SIGNING_KEY", "SELFOSC_SIGNING_KEY_FILE"):
        monkeypatch.delenv(name, raising=False)
    yield calls


def _udp_port() -> tuple[socket.socket, str]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock, f"udpout:127.0.0.1:{sock.getsockname()[1]}"


def test_missing_key_file_is_named_before_connecting(connect_calls: list[dict[str, Any]], tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no-such.key"
    code = main(["--connect", "udpout:127.0.0.1:9", "--signing-key-file", str(missing), "--profile", "falcon",
                 "tune-yaw"])
    err = capsys.readouterr().err
    assert code == 2
    assert f"--signing-key-file {missing}" in err
    assert connect_calls == []


def test_key_file_from_the_environment_is_named(connect_calls: list[dict[str, Any]], tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "env.key"
    monkeypatch.setenv("SELFOSC_SIGNING_KEY_FILE", str(missing))
    backup = tmp_path / "b.parm"
    backup.write_text("# vehicle_sysid: 1\n# vehicle_compid: 1\n# vehicle_mav_type: 12\n# vehicle_autopilot: 3\n"
                      "IPD_YAW_KI 0.05\n")
    code = main(["--connect", "udpout:127.0.0.1:9", "restore", str(backup)])
    err = capsys.readouterr().err
    assert code == 2
    assert f"SELFOSC_SIGNING_KEY_FILE={missing}" in err
    assert connect_calls == []


def test_bad_key_file_content_is_named(connect_calls: list[dict[str, Any]], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "empty.key"
    bad.write_text("")
    code = main(["--connect", "udpout:127.0.0.1:9", "--signing-key-file", str(bad), "--profile", "falcon",
                 "tune-yaw"])
    err = capsys.readouterr().err
    assert code == 2 and "empty.key" in err
    assert connect_calls == []


def test_key_file_reaches_the_link_and_is_never_printed(connect_calls: list[dict[str, Any]], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    key_file = tmp_path / "vehicle.key"
    key_file.write_text(SECRET_HEX + "\n")
    sock, url = _udp_port()
    try:
        with pytest.raises(ConnectCalled):
            main(["-vv", "--connect", url, "--signing-key-file", str(key_file), "--profile", "falcon", "tune-yaw"])
    finally:
        sock.close()
    (call,) = connect_calls
    assert call["signing_key"] == bytes.fromhex(SECRET_HEX)
    captured = capsys.readouterr()
    assert SECRET_HEX not in captured.out + captured.err


def test_key_from_the_environment_is_never_printed(connect_calls: list[dict[str, Any]],
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("SELFOSC_SIGNING_KEY", "correct horse battery staple")
    with pytest.raises(ConnectCalled):
        main(["-vv", "--connect", "udpout:127.0.0.1:9", "--profile", "falcon", "tune-yaw"])
    (call,) = connect_calls
    assert isinstance(call["signing_key"], bytes) and len(call["signing_key"]) == 32
    captured = capsys.readouterr()
    assert "correct horse" not in captured.out + captured.err


def test_no_key_no_signing(connect_calls: list[dict[str, Any]]) -> None:
    with pytest.raises(ConnectCalled):
        main(["--connect", "udpout:127.0.0.1:9", "--profile", "falcon", "tune-yaw"])
    (call,) = connect_calls
    assert "signing_key" not in call
