"""Issue 29's last tracebacks, hangs and misleading outcomes, each now one line with its exit
code: unbounded timeouts and worker counts, tls:// and ucx:// schedulers, TOML dates and
times, oversized or out-of-range tune specs, an empty --out, a scheduler that cannot be
reached or is no Dask scheduler (within --connect-timeout); and the trust of a scenario
file that names a law (its module is imported; __main__ and standard-library modules are
refused; scenario check --no-import)."""

from __future__ import annotations

import contextlib
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from wmr_ftc.cli import main
from wmr_ftc.errors import ConfigError
from wmr_ftc.presets import paper_scenario
from wmr_ftc.scenario_format import scenario_to_toml

CAMPAIGN = """
[campaign]
name = "bounds"
base = "paper"
controllers = ["mixed_gain"]
runs = 2
seed = {seed}
[overrides]
horizon = 1.0
"""
TUNE = """
[tune]
name = "t"
base = "paper"
trials = {trials}
runs_per_trial = 2
verify_runs = 2
[sampled]
rate_hz = 200.0
[search]
"controller.lambda3" = {{ low = 1.0, high = {high} }}
"""


def one_line_error(capsys, argv: list[str], code: int = 2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err
    # one line (argparse's usage errors print the usage before it)
    assert "Traceback" not in err and err.endswith("\n") and err.count("wmr-ftc: ") == 1, err
    assert err.startswith("usage:") or err.count("\n") == 1, err
    return err


@pytest.fixture
def spec(tmp_path) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(CAMPAIGN.format(seed=1))
    return path


@pytest.mark.parametrize("option, value, match", [
    ("--connect-timeout", "1e300", "expected at most 3600 s, got '1e300'"),
    ("--liveness-timeout", "7200", "expected at most 3600 s, got '7200'"),
    ("--workers", "100000", "expected an integer >= 1 and <= 1024, got '100000'"),
])
def test_campaign_numeric_options_are_bounded(spec, tmp_path, capsys, option, value, match):
    err = one_line_error(capsys, ["campaign", "run", str(spec), "--out", str(tmp_path / "s"), option, value])
    assert match in err and not (tmp_path / "s").exists()


def test_run_campaign_bounds_its_timeouts(spec, tmp_path):
    pytest.importorskip("distributed")
    from wmr_ftc.campaign.runner import run_campaign
    from wmr_ftc.campaign.spec import load_spec

    with pytest.raises(ConfigError, match=r"^`connect_timeout`: expected a number of seconds > 0 and <= 3600, "
                                          r"got 1e\+300$"):
        run_campaign(load_spec(spec), tmp_path / "s", connect_timeout=1e300)


@pytest.mark.parametrize("address, match", [
    ("tls://127.0.0.1:1", r"tls:// needs TLS certificates"),
    ("ucx://127.0.0.1:1", r"ucx:// needs the UCX transport"),
    ("wss://127.0.0.1:1", r"wss:// needs TLS certificates"),
])
def test_tls_and_ucx_schedulers_are_refused_in_one_line(spec, tmp_path, capsys, address, match):
    pytest.importorskip("distributed")
    err = one_line_error(capsys, ["campaign", "run", str(spec), "--out", str(tmp_path / "s"), "--scheduler", address,
                                  "--connect-timeout", "1"])
    assert "`--scheduler`: expected a tcp:// or ws:// address" in err
    assert pytest.importorskip("re").search(match, err)


HTTP_400 = b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 0\r\n\r\n"
HANG_GUARD_S = 180   # a subprocess that outlives this has hung (the silent peer hung distributed's Client for ever)


@pytest.fixture
def peer():
    """A local TCP server that accepts every connection and either stays silent (``None``)
    or answers with the given bytes and closes (an HTTP server's 400): its address."""
    servers = []

    def start(reply: bytes | None) -> str:
        srv = socket.create_server(("127.0.0.1", 0))
        held = []

        def serve() -> None:
            with contextlib.suppress(OSError):
                while True:
                    conn, _ = srv.accept()
                    held.append(conn)
                    if reply is not None:
                        conn.recv(65536)
                        conn.sendall(reply)
                        conn.close()

        threading.Thread(target=serve, daemon=True).start()
        servers.append(srv)
        return f"tcp://127.0.0.1:{srv.getsockname()[1]}"

    yield start
    for srv in servers:
        srv.close()


def run_cli(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wmr_ftc.cli", *argv], capture_output=True, text=True,
                          timeout=HANG_GUARD_S)


def one_line_failure(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert "resume with: wmr-ftc campaign run" in proc.stderr, proc.stderr
    return proc.stderr


def test_a_silent_peer_fails_within_the_connect_timeout(spec, tmp_path, peer):
    pytest.importorskip("distributed")
    address = peer(None)
    err = one_line_failure(run_cli(["campaign", "run", str(spec), "--out", str(tmp_path / "s"), "--scheduler",
                                    address, "--connect-timeout", "1"]))
    assert (f"`--scheduler`: the server at {address} accepted the connection but did not answer as a Dask "
            "scheduler within 1 s (no Dask handshake came back)") in err


def test_a_peer_of_another_protocol_is_no_dask_scheduler_not_out_of_memory(spec, tmp_path, peer, capsys):
    pytest.importorskip("distributed")
    address = peer(HTTP_400)
    err = one_line_error(capsys, ["campaign", "run", str(spec), "--out", str(tmp_path / "s"), "--scheduler",
                                  address, "--connect-timeout", "1"], code=1)
    assert (f"`--scheduler`: the server at {address} accepted the connection but did not answer as a Dask "
            "scheduler within 1 s (its reply is not Dask's protocol); every chunk committed before is kept; "
            "resume with: wmr-ftc campaign run") in err


def test_an_unroutable_scheduler_is_a_connection_failure_within_the_connect_timeout(spec, tmp_path):
    """The issue's case: it used to say "out of memory (MemoryError)". What answers there
    depends on the network (nothing: a timeout; no route: an OSError; a proxy: another
    protocol); each is a connection failure with the resume command, in one line."""
    pytest.importorskip("distributed")
    address = "tcp://10.255.255.1:8786"
    err = one_line_failure(run_cli(["campaign", "run", str(spec), "--out", str(tmp_path / "s"), "--scheduler",
                                    address, "--connect-timeout", "2"]))
    assert re.search(rf"`--scheduler`: (cannot reach the Dask scheduler at {address} within 2 s|the server at "
                     rf"{address} accepted the connection but did not answer as a Dask scheduler within 2 s)", err), err
    assert "MemoryError" not in err and "out of memory" not in err


def test_a_refused_scheduler_is_a_connection_failure(spec, tmp_path, capsys):
    pytest.importorskip("distributed")
    with socket.create_server(("127.0.0.1", 0)) as srv:
        address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    err = one_line_error(capsys, ["campaign", "run", str(spec), "--out", str(tmp_path / "s"), "--scheduler",
                                  address, "--connect-timeout", "1"], code=1)
    assert f"`--scheduler`: cannot reach the Dask scheduler at {address} within 1 s (ConnectionRefusedError" in err
    assert f"resume with: wmr-ftc campaign run {tmp_path / 's' / 'spec.toml'} --out {tmp_path / 's'}" in err


def test_toml_dates_and_times_are_refused_naming_the_key(tmp_path, capsys):
    text = scenario_to_toml(paper_scenario())
    assert "\nI_w = " in text
    lines = [("I_w = 07:32:00" if line.startswith("I_w = ") else line) for line in text.splitlines()]
    (tmp_path / "s.toml").write_text("\n".join(lines) + "\n")
    err = one_line_error(capsys, ["scenario", "check", str(tmp_path / "s.toml")])
    assert "`robot.I_w`: expected a number, string, boolean, table or array, got the TOML time 07:32:00" in err
    (tmp_path / "c.toml").write_text(CAMPAIGN.format(seed="2024-01-01"))
    err = one_line_error(capsys, ["campaign", "run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")])
    assert "`campaign.seed`: expected a number, string, boolean, table or array, got the TOML date 2024-01-01" in err


def test_tune_specs_pass_the_campaign_input_limits(tmp_path):
    from wmr_ftc.studies.tune.spec import load_tune_spec

    path = tmp_path / "t.toml"
    path.write_text(TUNE.format(trials=2, high="10**400").replace("10**400", "1" + "0" * 400))
    with pytest.raises(ConfigError, match=r"`search\.controller\.lambda3\.high`: expected a finite number"):
        load_tune_spec(path)
    path.write_text(TUNE.format(trials=10**10, high=20.0))
    with pytest.raises(ConfigError, match=r"^`tune\.trials`: expected at most 100000 trials, got 10000000000$"):
        load_tune_spec(path)
    path.write_text(TUNE.format(trials=2, high=20.0) + "#" * (5 * 1024 * 1024) + "\n")
    with pytest.raises(ConfigError, match=r"the tune spec has \d+ bytes, expected at most 4194304"):
        load_tune_spec(path)
    path.write_text(TUNE.format(trials=2, high=20.0).replace("[sampled]", "workers = 100000\n[sampled]"))
    with pytest.raises(ConfigError, match=r"^`tune\.workers`: expected at most 1024 threads, got 100000$"):
        load_tune_spec(path)


def test_tune_cli_bounds_trials_and_workers(tmp_path, capsys):
    path = tmp_path / "t.toml"
    path.write_text(TUNE.format(trials=2, high=20.0))
    for option, value in (("--trials", "1e10"), ("--trials", "10000000000"), ("--workers", "100000")):
        err = one_line_error(capsys, ["tune", str(path), "--out", str(tmp_path / "o"), option, value])
        assert f"argument {option}: expected an integer >= 1 and <=" in err


@pytest.mark.parametrize("argv", [["simulate", "paper", "--out", ""], ["simulate", "paper", "--out", "  "],
                                  ["reproduce", "--out", ""]])
def test_an_empty_out_is_refused(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = one_line_error(capsys, argv)
    assert "argument --out: expected a path" in err and list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- trust: naming a law imports it
def _scenario_with_law(tmp_path: Path, law: str) -> Path:
    text = scenario_to_toml(paper_scenario()).replace('law = "mixed_gain"', f'law = "{law}"', 1)
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("law, match", [
    ("unittest.__main__:main", "a __main__ module is a program, never imported as a law"),
    ("this:s", "modules of the standard library are never imported as laws"),
    ("antigravity:webbrowser", "modules of the standard library are never imported as laws"),
])
def test_main_and_standard_library_modules_are_refused_unimported(tmp_path, capsys, law, match):
    import sys

    before = set(sys.modules)
    err = one_line_error(capsys, ["scenario", "check", str(_scenario_with_law(tmp_path, law))])
    assert "`controller.law`" in err and match in err
    assert "Beautiful is better than ugly" not in capsys.readouterr().out
    assert law.split(":")[0] not in set(sys.modules) - before


def test_scenario_check_no_import_and_its_help(tmp_path, capsys):
    path = _scenario_with_law(tmp_path, "no_such_module_xyz:law")
    assert main(["scenario", "check", "--no-import", str(path)]) == 0
    assert "the law was not imported: its gains and its output are unchecked" in capsys.readouterr().out
    one_line_error(capsys, ["scenario", "check", str(path)])      # imported: it does not exist
    one_line_error(capsys, ["scenario", "check", "--no-import", str(_scenario_with_law(tmp_path, "this:s"))])
    with pytest.raises(SystemExit):
        main(["scenario", "check", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "importing a module runs its code" in help_text and "as trusted as a Python file" in help_text
    assert "--no-import" in help_text
