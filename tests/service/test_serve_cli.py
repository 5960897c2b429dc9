"""selfosc-mav serve's own checks: the --http address, loopback unless --allow-remote."""

from __future__ import annotations

import pytest

from selfosc_mav.cli import main
from selfosc_mav.cli_serve import parse_http
from selfosc_mav.errors import ConfigError


def test_http_addresses() -> None:
    assert parse_http("127.0.0.1:8088", False) == ("127.0.0.1", 8088)
    assert parse_http("localhost:0", False) == ("localhost", 0)
    assert parse_http("[::1]:9000", False) == ("::1", 9000)
    assert parse_http("0.0.0.0:8088", True) == ("0.0.0.0", 8088)


@pytest.mark.parametrize("text, named", [("0.0.0.0:8088", "--allow-remote"), ("vehicle.local:80", "--allow-remote"),
                                         ("127.0.0.1", "HOST:PORT"), ("127.0.0.1:http", "'http'"),
                                         ("127.0.0.1:70000", "0..65535")])
def test_bad_http_addresses(text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        parse_http(text, False)


def test_serve_refuses_a_remote_bind_before_connecting(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["serve", "--connect", "udpout:127.0.0.1:9", "--http", "0.0.0.0:0"])
    assert code == 2
    assert "--allow-remote" in capsys.readouterr().err
