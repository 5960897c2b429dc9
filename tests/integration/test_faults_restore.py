"""Issue 10 item 6 over real UDP: ``selfosc-mav restore`` against the lock-step simulator.

A backup of another vehicle (other system id) or of another dialect (IPD_* gains on a stock ArduSub) is
refused and nothing is written; a file with a name the vehicle does not have writes nothing; a dry run shows
the diff and writes nothing; a write that fails mid-way puts back every value already changed; through a lossy
link the vehicle ends with all of the file or none of it.

"Nothing written" is checked twice: the simulator's ``--params-file`` (rewritten after every accepted PARAM_SET,
sim/README.md) is unchanged, and a second ground station reads the values back. Most runs call the CLI's
``main`` in-process (real UDP all the same; it saves the 1.6 s interpreter start per run), one runs it as a user
would, as ``python -m selfosc_mav``; the tests that leave the vehicle as they found it share one simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from selfosc_mav.backup import BackupIdentity, format_backup, read_backup
from selfosc_mav.cli import main
from sim.pytest_plugin import SimFactory
from sim.testing import SimProcess
from tests.integration.conftest import Observer, run_cli
from tests.support.lossy_proxy import LossyProxy

#: The simulator's identity (sim/README.md "MAVLink surface": HEARTBEAT type SUBMARINE = 12, autopilot
#: ARDUPILOTMEGA = 3, from system SYSID_THISMAV = 1 component 1).
SIM = BackupIdentity(system_id=1, component_id=1, mav_type=12, autopilot=3)
#: Simulator defaults of the yaw I-PD gains (params/sim-defaults.parm).
DEFAULTS = {"IPD_YAW_KI": 0.05, "IPD_YAW_KP": 0.3, "IPD_YAW_KD": 0.2, "IPD_YAW_FF": 0.0}
#: What the test restores: every value different from the defaults.
TARGET = {"IPD_YAW_KI": 0.07, "IPD_YAW_KP": 0.4, "IPD_YAW_KD": 0.25, "IPD_YAW_FF": 0.1}


def _write_backup(path: Path, values: dict[str, float], identity: BackupIdentity = SIM,
                  dialect: str | None = "ipd") -> Path:
    path.write_text(format_backup(values, identity, dialect=dialect, axis="yaw", profile="falcon"))
    return path


def _values(obs: Observer, names: list[str]) -> dict[str, float]:
    """The vehicle's values now, as a second ground station reads them."""
    # the vehicle echoes every PARAM_SET to each peer: drop the echoes queued since the last look
    while obs.conn.recv_match(blocking=False) is not None:
        pass
    return {name: obs.read_param(name) for name in names}


def _f32(values: dict[str, float]) -> dict[str, float]:
    return {k: float(np.float32(v)) for k, v in values.items()}


def _restore(capsys: pytest.CaptureFixture[str], address: str, backup: Path, *extra: str,
             sysid: str | None = "1") -> tuple[int, str, str]:
    """``selfosc-mav restore`` in-process; ``--sysid 1`` picks the simulator at its first heartbeat."""
    capsys.readouterr()
    pick = ["--sysid", sysid] if sysid is not None else []
    code = main(["--connect", f"udpout:{address}", "--connect-timeout", "10", *pick, "restore", str(backup), *extra])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def shared(selfosc_sim_module: SimFactory,
           tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[SimProcess, Path, Observer]]:
    """One lock-step FALCON simulator for the tests that leave its parameters at the defaults."""
    params = tmp_path_factory.mktemp("shared-sim") / "sim.parm"
    sim = selfosc_sim_module("--profile", "falcon", lockstep=True, speedup=20, params_file=params)
    obs = Observer(sim.address)
    try:
        yield sim, params, obs
    finally:
        obs.close()


def _snapshot(params: Path) -> str | None:
    return params.read_text() if params.exists() else None


def _at_defaults(obs: Observer) -> None:
    assert _values(obs, list(DEFAULTS)) == _f32(DEFAULTS)


def test_dry_run_shows_the_diff_and_writes_nothing(shared: tuple[SimProcess, Path, Observer], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    sim, params, obs = shared
    before = _snapshot(params)
    backup = _write_backup(tmp_path / "b.parm", {"IPD_YAW_KI": 0.07, "IPD_YAW_KP": 0.3})
    code, out, err = _restore(capsys, sim.address, backup, "--dry-run")
    assert code == 0, err
    lines = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.strip().startswith("IPD_")}
    assert lines["IPD_YAW_KI"] == ["0.0500000007", "0.07", "changed"]  # vehicle value (float32), file value
    assert lines["IPD_YAW_KP"] == ["0.300000012", "0.3", "unchanged"]
    assert "dry run: 1 of 2 parameters would change; nothing written" in out
    assert _snapshot(params) == before  # the simulator saved no PARAM_SET
    assert not list(tmp_path.glob("pre-restore-*"))
    _at_defaults(obs)


def test_unknown_name_writes_nothing(shared: tuple[SimProcess, Path, Observer], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    sim, params, obs = shared
    before = _snapshot(params)
    backup = _write_backup(tmp_path / "b.parm", {"IPD_YAW_KI": 0.07, "IPD_YAW_KQ": 1.0, "IPD_YAW_KP": 0.4})
    code, out, err = _restore(capsys, sim.address, backup)
    assert code == 2, out + err
    assert "the vehicle has no parameter IPD_YAW_KQ; nothing written" in err
    assert _snapshot(params) == before
    _at_defaults(obs)


def test_failed_write_mid_way_puts_everything_back(shared: tuple[SimProcess, Path, Observer], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    sim, _, obs = shared
    # IPD_YAW_FF is clamped to [-1, 1] by the vehicle (sim/params.py): 5 is stored as 1, so its write cannot be
    # verified -- after KI and KP were written, before KD.
    values = {"IPD_YAW_KI": 0.07, "IPD_YAW_KP": 0.4, "IPD_YAW_FF": 5.0, "IPD_YAW_KD": 0.25}
    backup = _write_backup(tmp_path / "b.parm", values)
    code, out, err = _restore(capsys, sim.address, backup)
    assert code == 1, out + err
    assert "write of parameter IPD_YAW_FF not verified" in err
    assert "restored IPD_YAW_KI, IPD_YAW_KP, IPD_YAW_FF" in err
    _at_defaults(obs)
    (saved,) = tmp_path.glob("pre-restore-*.parm")  # the values before, saved before the first write
    assert _f32(read_backup(saved).values) == _f32({n: DEFAULTS[n] for n in values})


def test_restore_as_a_user_runs_it(shared: tuple[SimProcess, Path, Observer], tmp_path: Path) -> None:
    sim, _, obs = shared
    backup = _write_backup(tmp_path / "b.parm", TARGET)
    run = run_cli("--connect", f"udpout:{sim.address}", "--sysid", "1", "restore", str(backup), timeout_s=60.0)
    assert run.code == 0, run.stderr
    assert "restored 4 parameters" in run.stdout and "(4 written, each read back equal; 0 already" in run.stdout
    assert _values(obs, list(TARGET)) == _f32(TARGET)
    # the values found before are a new backup, with the connected vehicle's identity
    (before,) = tmp_path.glob("pre-restore-*.parm")
    saved = read_backup(before)
    assert saved.identity == SIM and saved.dialect == "ipd"
    assert _f32(saved.values) == _f32(DEFAULTS)  # 9 significant digits: float32 round-trips exactly
    # ... which puts the vehicle back as it was
    run = run_cli("--connect", f"udpout:{sim.address}", "--sysid", "1", "restore", str(before), timeout_s=60.0)
    assert run.code == 0, run.stderr
    _at_defaults(obs)


def test_plain_file_refused_without_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plain = tmp_path / "plain.parm"
    plain.write_text("IPD_YAW_KI 0.07\n")
    code, _, err = _restore(capsys, "127.0.0.1:9", plain)  # refused before connecting: no vehicle needed
    assert code == 2 and "pass --force" in err


def test_backup_of_another_vehicle_refused(start_sim: Callable[..., SimProcess], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "sim-falcon.parm"
    params.write_text("SYSID_THISMAV 7\n")  # the simulator is system 7 now
    sim = start_sim("falcon")
    backup = _write_backup(tmp_path / "b.parm", TARGET)  # made on system 1
    # --force does not override an identity mismatch
    code, out, err = _restore(capsys, sim.address, backup, "--force", sysid="7")
    assert code == 2, out + err
    assert "is of another vehicle (system id differ" in err and "nothing written" in err
    assert params.read_text() == "SYSID_THISMAV 7\n"
    obs = Observer(sim.address)
    try:
        for name, value in DEFAULTS.items():
            obs.conn.mav.param_request_read_send(7, 1, name.encode(), -1)
            msg = obs.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            while msg is not None and msg.param_id != name:
                msg = obs.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            assert msg is not None and float(msg.param_value) == pytest.approx(value, abs=1e-7)
    finally:
        obs.close()


def test_ipd_backup_on_a_stock_ardusub_refused(start_sim: Callable[..., SimProcess], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    sim = start_sim("falcon", "--autopilot", "ardusub")  # serves no IPD_* (sim/README.md --autopilot)
    backup = _write_backup(tmp_path / "b.parm", TARGET)
    code, out, err = _restore(capsys, sim.address, backup)
    assert code == 2, out + err
    assert "holds ipd parameters but the vehicle has no IPD_YAW_KI" in err
    assert not (tmp_path / "sim-falcon.parm").exists()


def _lossy_restore(start_sim: Callable[..., SimProcess], observer: Callable[[str], Observer], tmp_path: Path,
                   capsys: pytest.CaptureFixture[str], seed: int) -> None:
    sim = start_sim("falcon")
    backup = _write_backup(tmp_path / "b.parm", TARGET)
    with LossyProxy(upstream=sim.address, loss=0.1, latency_s=0.05, jitter_s=0.02, duplicate=0.05,
                    seed=seed) as proxy:
        code, out, err = _restore(capsys, proxy.address, backup, "--param-timeout", "20")
        dropped = proxy.counters.dropped
    assert code in (0, 1), out + err
    final = _values(observer(sim.address), list(TARGET))
    expected = _f32(TARGET) if code == 0 else _f32(DEFAULTS)
    assert final == expected, (code, dropped, err)  # all of the file or none of it
    assert sum(dropped.values()) > 0  # the proxy did lose datagrams


def test_lossy_link_all_or_nothing(start_sim: Callable[..., SimProcess], observer: Callable[[str], Observer],
                                   tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _lossy_restore(start_sim, observer, tmp_path, capsys, seed=1)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(2, 12))
def test_lossy_link_all_or_nothing_more_seeds(start_sim: Callable[..., SimProcess],
                                              observer: Callable[[str], Observer], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str], seed: int) -> None:
    _lossy_restore(start_sim, observer, tmp_path, capsys, seed=seed)
