"""service.config and ``motioncal config show``: TOML, environment overrides, the token."""

from __future__ import annotations

import argparse
import dataclasses
import json
import stat
from pathlib import Path

import pytest

from service.cli import COMMANDS, build_parser, main
from service.config import (
    REDACTED,
    SETTINGS,
    ConfigError,
    Device,
    RefusedError,
    Settings,
    add_flags,
    ensure_token,
    flag_values,
    load_settings,
    with_saved_token,
)

TOML = """
[server]
host = "127.0.0.1"
port = 9123
data_dir = "{data}"

[auth]
token = "from-the-file"
open_reads = true

[limits]
max_points = 1000
solve_timeout_s = 2.5

[motion]
max_speed = 0.05
workspace_min = [-0.5, -0.5, 0.0]

[robots.cell]
url = "ur://127.0.0.2"
model = "ur10e"

[robots.spare]
url = "sim"

[cameras.oak]
url = "oak://"
"""


def write_config(tmp_path: Path, text: str = TOML) -> Path:
    path = tmp_path / "motioncal.toml"
    path.write_text(text.format(data=tmp_path / "data"))
    return path


def test_defaults_bind_loopback_and_need_a_token() -> None:
    s = load_settings(env={})
    assert s.host == "127.0.0.1" and s.token is None and not s.open_reads
    assert s.robots == (Device("sim", "sim", "ur5e"),) and s.cameras == (Device("sim", "sim"),)


def test_the_file_sets_every_section(tmp_path) -> None:
    s = load_settings(write_config(tmp_path), env={})
    assert (s.port, s.data_dir, s.token, s.token_source) == (
        9123,
        tmp_path / "data",
        "from-the-file",
        "config",
    )
    assert s.open_reads and s.max_points == 1000 and s.solve_timeout_s == 2.5
    assert s.motion.max_speed == 0.05 and s.motion.workspace_min == (-0.5, -0.5, 0.0)
    assert s.motion.max_acceleration == 0.5  # untouched keys keep their defaults
    assert s.robot("cell") == Device("cell", "ur://127.0.0.2", "ur10e")
    assert s.robot("spare").model == "ur5e" and s.camera("oak").url == "oak://"
    assert s.robot("nope") is None


def test_environment_overrides_the_file_and_flags_override_both(tmp_path) -> None:
    path = write_config(tmp_path)
    env = {"MOTIONCAL_PORT": "9999", "MOTIONCAL_TOKEN": "from-env", "MOTIONCAL_OPEN_READS": "no"}
    s = load_settings(path, env=env)
    assert (s.port, s.token, s.token_source, s.open_reads) == (9999, "from-env", "env", False)
    s = load_settings(path, env=env, port=7000, data_dir=str(tmp_path / "x"))
    assert s.port == 7000 and s.data_dir == tmp_path / "x"
    s = load_settings(env={"MOTIONCAL_CONFIG": str(path)})
    assert s.config_file == path and s.port == 9123


@pytest.mark.parametrize(
    ("text", "env", "message"),
    [
        ("[server]\nport = -1\n", {}, r"\[server\]\.port: expected a non-negative integer"),
        ("[server]\nbogus = 1\n", {}, r"\[server\]\.bogus: unknown key"),
        ("[nonsense]\n", {}, r"\[nonsense\]: unknown section"),
        ("[auth]\nopen_reads = 'yes'\n", {}, r"open_reads: expected true or false"),
        ("[limits]\nsolve_timeout_s = 0\n", {}, r"solve_timeout_s: expected a positive number"),
        ("[motion]\nworkspace_max = [1, 2]\n", {}, r"workspace_max: expected 3 numbers"),
        ("[robots.x]\nurl = 'sim'\nmodel = 'ur99'\n", {}, r"\[robots\.x\]\.model"),
        ("[cameras.x]\nmodel = 'a'\nurl = 'sim'\n", {}, r"\[cameras\.x\]\.model: unknown key"),
        ("not toml [", {}, "not valid TOML"),
        ("", {"MOTIONCAL_PORT": "eighty"}, "env MOTIONCAL_PORT: expected a non-negative integer"),
        ("", {"MOTIONCAL_PORT": "70000"}, r"port: expected 0\.\.65535"),
    ],
)
def test_bad_values_are_refused_naming_the_key(tmp_path, text, env, message) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_settings(path, env=env)


def test_a_missing_file_is_named(tmp_path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_settings(tmp_path / "absent.toml", env={})


def test_a_token_is_generated_once_saved_private_and_reused(tmp_path) -> None:
    s = Settings(data_dir=tmp_path / "data")
    first, generated = ensure_token(s)
    assert generated and first.token and first.token_source == "generated"
    token_file = tmp_path / "data" / "token"
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    again, generated = ensure_token(s)
    assert not generated and again.token == first.token and again.token_source == "file"
    assert with_saved_token(s).token == first.token
    configured = Settings(data_dir=tmp_path / "data", token="mine", token_source="env")
    assert ensure_token(configured) == (configured, False)


def test_config_show_prints_the_effective_configuration_without_the_token(
    tmp_path, capsys, monkeypatch
) -> None:
    path = write_config(tmp_path)
    monkeypatch.setenv("MOTIONCAL_TOKEN", "sekrit-token-value")
    monkeypatch.setenv("MOTIONCAL_PORT", "9444")
    assert main(["config", "show", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    assert "sekrit-token-value" not in out and "from-the-file" not in out
    assert REDACTED in out and "port = 9444" in out and 'token_source = "env"' in out
    assert '[robots.cell]\nurl = "ur://127.0.0.2"' in out
    assert main(["config", "show", "--config", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["auth"]["token"] == REDACTED and doc["server"]["port"] == 9444
    assert doc["motion"]["max_speed"] == 0.05 and doc["cameras"] == {"oak": {"url": "oak://"}}


def test_config_show_refuses_a_bad_file_readably(tmp_path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[server]\nport = 'x'\n")
    assert main(["config", "show", "--config", str(path)]) == 2
    assert "[server].port" in capsys.readouterr().err


# a field's type -> (an environment value, what it reads as)
ENV_VALUES = {
    "int": ("7", 7),
    "float": ("2.5", 2.5),
    "bool": ("on", True),
    "str": ("abc", "abc"),
    "str | None": ("abc", "abc"),
    "Path": ("/tmp/mc", Path("/tmp/mc")),
}


def test_every_scalar_setting_has_a_table_and_an_environment_variable(tmp_path) -> None:
    doc = Settings().redacted()
    kinds = {f.name: f.type for f in dataclasses.fields(Settings)}
    for name, spec in SETTINGS.items():
        assert name in doc[spec.section], name
        text, value = ENV_VALUES[kinds[name]]
        assert getattr(load_settings(env={spec.env_var(name): text}), name) == value, name
        path = tmp_path / f"{name}.toml"
        path.write_text(f"[{spec.section}]\n{name} = {{}}\n")
        with pytest.raises(ConfigError, match=rf"\[{spec.section}\]\.{name}: expected"):
            load_settings(path, env={})


def test_bounds_hold_however_a_setting_is_given() -> None:
    with pytest.raises(ConfigError, match=r"port: expected 0\.\.65535, got 70000"):
        Settings(port=70000)
    with pytest.raises(ConfigError, match=r"port: expected 0\.\.65535, got -1"):
        load_settings(env={}, port=-1)
    with pytest.raises(ConfigError, match="solve_timeout_s: expected a positive number"):
        Settings(solve_timeout_s=0)
    with pytest.raises(ConfigError, match="max_points: expected a non-negative integer"):
        Settings(max_points=-1)
    assert Settings(solve_timeout_s=120, solve_workers=0).solve_timeout_s == 120


def test_the_serve_flags_are_the_declared_ones(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    add_flags(parser)
    args = parser.parse_args(["--port", "9000", "--data-dir", str(tmp_path / "d")])
    assert flag_values(args) == {"host": None, "port": 9000, "data_dir": str(tmp_path / "d")}
    s = load_settings(env={"MOTIONCAL_PORT": "9999"}, **flag_values(args))
    assert (s.host, s.port, s.data_dir) == ("127.0.0.1", 9000, tmp_path / "d")
    assert "bind address (default 127.0.0.1)" in parser.format_help()


def test_requests_are_resolved_against_the_configured_devices_and_caps() -> None:
    s = Settings(robots=(Device("a", "sim", "ur5e"), Device("b", "sim", "ur10e")))
    assert s.device("robot", None).name == "a" and s.device("robot", "b").model == "ur10e"
    assert s.device("camera", None) == Device("sim", "sim")
    with pytest.raises(RefusedError, match=r"no configured robot 'c' \(configured: \['a', 'b'\]\)"):
        s.device("robot", "c")
    with pytest.raises(RefusedError, match="no camera is configured") as refused:
        Settings(cameras=()).device("camera", None)
    assert refused.value.key == ("camera",)
    caps = s.motion
    assert s.capped_motion(None, None) == (caps.max_speed, caps.max_acceleration)
    assert s.capped_motion(caps.max_speed / 2, None)[0] == caps.max_speed / 2
    with pytest.raises(RefusedError, match="over the configured cap") as refused:
        s.capped_motion(None, caps.max_acceleration * 2)
    assert refused.value.key == ("acceleration",)


def test_the_cli_registers_one_subcommand_per_command_module() -> None:
    parser = build_parser()
    names = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    # a module named for a Python keyword carries PEP 8's trailing underscore (import_)
    assert list(names) == [m.__name__.rsplit(".", 1)[1].removesuffix("_") for m in COMMANDS]


@pytest.mark.parametrize(
    ("motion", "key"),
    [
        ("max_speed = 50", r"\[motion\]\.max_speed"),
        ("max_acceleration = 1000", r"\[motion\]\.max_acceleration"),
        ("max_speed = 1e-300", r"\[motion\]\.max_speed"),
        ("max_acceleration = 1e-300", r"\[motion\]\.max_acceleration"),
        ("workspace_min = [0.5, -0.9, -0.2]\nworkspace_max = [0.4, 0.9, 1.2]", "workspace_max"),
        ("workspace_min = [0, 0, 0]\nworkspace_max = [1, 1, 0]", "workspace_max"),
    ],
)
def test_motion_limits_outside_the_bounds_are_refused(tmp_path, motion, key) -> None:
    """Issue 12, finding 8: ``max_speed = 50``, ``max_acceleration = 1000`` and an
    inverted box were accepted; the bounds of planner.limits apply to the configuration."""
    path = tmp_path / "c.toml"
    path.write_text(f"[motion]\n{motion}\n")
    with pytest.raises(ConfigError, match=key):
        load_settings(path, env={})


def test_the_configuration_bounds_are_the_limits_bounds(tmp_path) -> None:
    from planner.limits import MAX_ACCELERATION, MAX_SPEED, MIN_ACCELERATION, MIN_SPEED

    path = tmp_path / "c.toml"
    for speed, acc in ((MIN_SPEED, MIN_ACCELERATION), (MAX_SPEED, MAX_ACCELERATION)):
        path.write_text(f"[motion]\nmax_speed = {speed}\nmax_acceleration = {acc}\n")
        s = load_settings(path, env={})
        assert (s.motion.max_speed, s.motion.max_acceleration) == (speed, acc)
    with pytest.raises(ConfigError, match="max_speed"):
        Settings(data_dir=tmp_path, motion=dataclasses.replace(s.motion, max_speed=MAX_SPEED * 2))
