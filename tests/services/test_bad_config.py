"""Bad configuration stops every program at start: one line naming the field, exit 2.

Each program (``up``, ``serve`` of every service, ``run``, ``status``, ``query``,
``health``) with a bad ``M3P2I_*`` value, an endpoint that is not one, a
``--config`` file that is missing, malformed JSON5, holds an unknown field or a
bad value, and a bad value in a scenario config. ``main`` is called in-process
(nothing starts before the check); the console script once as a process, for
the exit code and the absence of a traceback.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from m3p2i_aip.cli.main import main
from m3p2i_aip.services.manifest import service_names

from tests.support import watchdog

_watchdog = watchdog(120.0)

#: Every program, as its command line (none gets far enough to open a bus).
PROGRAMS = {
    "up": ["up", "push-pull", "--quiet", "--until-done", "--start-timeout", "5"],
    **{f"serve {s}": ["serve", s] for s in service_names()},
    "run": ["run", "push-pull", "--quiet", "--timeout", "0.1"],
    "status": ["status", "--timeout", "0.5"],
    "query": ["query", "controller", "--timeout", "0.5"],
    "health": ["health", "bridge", "--timeout", "0.5"],
}
#: The programs with the bus flags (``--config``); the others read M3P2I_CONFIG.
WITH_FLAGS = {name for name in PROGRAMS if name not in ("up", "run")}


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.startswith("M3P2I_") and name != "M3P2I_SCENARIOS":
            monkeypatch.delenv(name)


def _files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Settings files: (path, the field the error names)."""
    (tmp_path / "malformed.json5").write_text('{ mode: "client",\n connect: [tcp/1')
    (tmp_path / "unknown.json5").write_text('{ mode: "client", bogus_field: 1 }')
    (tmp_path / "value.json5").write_text("{ robot: 'a/b' }")
    return {
        "missing": (tmp_path / "missing.json5", "config_file"),
        "malformed": (tmp_path / "malformed.json5", "JSON5"),
        "unknown": (tmp_path / "unknown.json5", "bogus_field"),
        "value": (tmp_path / "value.json5", "robot"),
    }


def _stops(argv: list[str], field: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (argv, err)
    assert err and err[-1].startswith("m3p2i") and "error:" in err[-1], (argv, err)
    assert field in err[-1], (argv, field, err[-1])
    assert not any("Traceback" in line for line in err)


@pytest.mark.parametrize("program", sorted(PROGRAMS))
@pytest.mark.parametrize(
    ("var", "value", "field"),
    [
        ("M3P2I_MODE", "bogus", "mode"),
        ("M3P2I_CONNECT", "notanendpoint", "connect"),
        ("M3P2I_ROOT_CA", "/nonexistent/ca.pem", "root_ca"),
    ],
)
def test_a_bad_environment_value_stops_it(
    program: str, var: str, value: str, field: str, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    monkeypatch.setenv(var, value)
    _stops(PROGRAMS[program], field, capsys)


@pytest.mark.parametrize("program", sorted(PROGRAMS))
@pytest.mark.parametrize("which", ["missing", "malformed", "unknown", "value"])
def test_a_bad_settings_file_stops_it(
    program: str, which: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    path, field = _files(tmp_path)[which]
    if program in WITH_FLAGS:
        argv = [*PROGRAMS[program], "--config", str(path)]
    else:
        monkeypatch.setenv("M3P2I_CONFIG", str(path))
        argv = PROGRAMS[program]
    _stops(argv, field, capsys)


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["up", "push-pull", "--quiet", "--scenario-config", '{"bogus": 1}'], "bogus"),
        (
            ["up", "push-pull", "--quiet", "--scenario-config", '{"weights": {"box_goal": "x"}}'],
            "weights.box_goal",
        ),
        (["up", "push-pull", "--quiet", "--scenario-config", "{not json"], "scenario-config"),
        (
            ["serve", "m3p2i", "--scenario-config", '{"controller": {"horizon": -1}}'],
            "controller.horizon",
        ),
        (["serve", "worker", "--threads", "0"], "--threads"),
        (["serve", "observer", "--delta", "-1"], "--delta"),
        (["run", "push-pull", "--quiet", "--delta", "-1"], "--delta"),
        (["up", "push-pull", "--quiet", "--listen", "notanendpoint"], "listen"),
        (["up", "push-pull", "--quiet", "--listen", "tcp/0.0.0.0:7447"], "listen"),
        (["serve", "router", "--listen", "tcp/0.0.0.0:7447"], "listen"),
        (["status", "--connect", "notanendpoint"], "connect"),
        (["serve", "bridge", "--listen", "tcp/"], "listen"),
        (["query", "planner", "--robot", "a/b"], "robot"),
    ],
)
def test_a_bad_scenario_config_or_option_stops_it(
    argv: list[str], field: str, capsys: pytest.CaptureFixture[str]
) -> None:
    _stops(argv, field, capsys)


def test_an_option_from_the_environment_is_checked_too(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("M3P2I_CLOCK", "bogus")
    _stops(["serve", "bridge"], "M3P2I_CLOCK", capsys)


def test_the_console_script_exits_2_with_one_line(tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("m3p2i")
    env = {k: v for k, v in os.environ.items() if not k.startswith("M3P2I_")}
    for argv, extra, field in (
        (["serve", "bridge"], {"M3P2I_MODE": "bogus"}, "mode"),
        (["up", "push-pull", "--quiet"], {"M3P2I_CONFIG": str(tmp_path / "none.json5")},
         "config_file"),
    ):  # fmt: skip
        proc = subprocess.run(
            [str(script), *argv], env={**env, **extra}, capture_output=True, text=True,
            timeout=60, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, proc.stderr
        assert len(lines) == 1 and field in lines[0] and "Traceback" not in proc.stderr, lines
