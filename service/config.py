"""The service's configuration: one TOML file, overridden by environment variables.

Layout of the file (every key optional)::

    [server]
    host = "127.0.0.1"          # bind address; loopback by default
    port = 8321
    data_dir = "/var/lib/motioncal"

    [auth]
    token = "..."               # or env MOTIONCAL_TOKEN; generated on first start if none
    open_reads = false          # true: GET endpoints need no token

    [limits]
    max_body_bytes = 8388608    # request bodies larger than this: 413
    max_points = 500000         # image points per solve request: more is 413
    solve_timeout_s = 60.0      # a solve that takes longer: 504 (its worker is killed)
    solve_workers = 1           # solver worker processes (0: solve in a thread, no kill)
    device_probe_timeout_s = 3.0

    [motion]                    # drivers.interfaces.MotionLimits, applied to every routine
    max_speed = 0.1
    max_acceleration = 0.5
    workspace_min = [-0.9, -0.9, -0.2]
    workspace_max = [0.9, 0.9, 1.2]

    [robots.cell]               # name -> device URL for drivers.registry (and the UR model)
    url = "ur://192.168.1.10"
    model = "ur5e"

    [cameras.oak]
    url = "oak://"

Every scalar key can be overridden by ``MOTIONCAL_<KEY>`` (``MOTIONCAL_PORT``,
``MOTIONCAL_TOKEN``, ``MOTIONCAL_OPEN_READS``...); ``MOTIONCAL_CONFIG`` names
the file. Clients name configured devices; no endpoint takes a device URL,
a path or a command from the client.
"""

from __future__ import annotations

import dataclasses
import math
import os
import secrets
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner.limits import MotionLimits

ENV_PREFIX = "MOTIONCAL_"
CONFIG_ENV = "MOTIONCAL_CONFIG"
TOKEN_FILE = "token"
REDACTED = "***redacted***"
MAX_PORT = 65535


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names the key and its source."""


@dataclass(frozen=True)
class Device:
    """A configured robot or camera: its name (what clients ask for) and its registry URL."""

    name: str
    url: str
    model: str | None = None  # robots: the UR model the planner uses


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "motioncal"


@dataclass(frozen=True)
class Settings:
    """The effective configuration (file, then environment, then command-line flags)."""

    host: str = "127.0.0.1"
    port: int = 8321
    data_dir: Path = field(default_factory=default_data_dir)
    token: str | None = None
    token_source: str = "unset"  # "env", "config", "file", "generated", "unset"
    open_reads: bool = False
    max_body_bytes: int = 8 * 1024 * 1024
    max_points: int = 500_000
    solve_timeout_s: float = 60.0
    solve_workers: int = 1
    device_probe_timeout_s: float = 3.0
    motion: MotionLimits = field(default_factory=MotionLimits)
    robots: tuple[Device, ...] = (Device("sim", "sim", "ur5e"),)
    cameras: tuple[Device, ...] = (Device("sim", "sim"),)
    config_file: Path | None = None

    def robot(self, name: str) -> Device | None:
        return next((d for d in self.robots if d.name == name), None)

    def camera(self, name: str) -> Device | None:
        return next((d for d in self.cameras if d.name == name), None)

    @property
    def db_path(self) -> Path:
        return self.data_dir / "motioncal.db"

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    def redacted(self) -> dict[str, Any]:
        """The configuration as a JSON-ready dict, the token replaced by a marker."""
        doc = {
            "config_file": None if self.config_file is None else str(self.config_file),
            "server": {"host": self.host, "port": self.port, "data_dir": str(self.data_dir)},
            "auth": {
                "token": None if self.token is None else REDACTED,
                "token_source": self.token_source,
                "open_reads": self.open_reads,
            },
            "limits": {k: getattr(self, k) for k in _SECTIONS["limits"]},
            "motion": {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self.motion).items()
            },
            "robots": {d.name: {"url": d.url, "model": d.model} for d in self.robots},
            "cameras": {d.name: {"url": d.url} for d in self.cameras},
        }
        return doc


# section -> the Settings fields it holds (scalars, overridable from the environment)
_SECTIONS: dict[str, tuple[str, ...]] = {
    "server": ("host", "port", "data_dir"),
    "auth": ("token", "open_reads"),
    "limits": (
        "max_body_bytes",
        "max_points",
        "solve_timeout_s",
        "solve_workers",
        "device_probe_timeout_s",
    ),
}
_FIELD_TYPES = {f.name: f.type for f in dataclasses.fields(Settings)}
_ROBOT_MODELS = ("ur3e", "ur5e", "ur10e", "ur16e")


def _coerce(name: str, value: Any, where: str) -> Any:
    """A file or environment value to the type of Settings field ``name``."""
    kind = _FIELD_TYPES[name]
    from_env = isinstance(value, str) and where.startswith("env ")
    try:
        if kind == "bool":
            if from_env:
                low = value.strip().lower()
                if low not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError
                return low in ("1", "true", "yes", "on")
            if not isinstance(value, bool):
                raise ValueError
            return value
        if kind == "int":
            if isinstance(value, bool):
                raise ValueError
            number = int(value) if from_env or isinstance(value, int) else None
            if number is None or number < 0:
                raise ValueError
            return number
        if kind == "float":
            if isinstance(value, bool):
                raise ValueError
            number = float(value)
            if not math.isfinite(number) or number <= 0:
                raise ValueError
            return number
        if kind == "Path":
            if not isinstance(value, str) or not value:
                raise ValueError
            return Path(value).expanduser()
        if not isinstance(value, str) or not value:
            raise ValueError
        return value
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected {_describe(kind)}, got {value!r}") from None


def _describe(kind: str) -> str:
    return {
        "bool": "true or false",
        "int": "a non-negative integer",
        "float": "a positive number",
        "Path": "a directory path",
    }.get(kind, "a non-empty string")


def _devices(raw: Any, section: str, robots: bool) -> tuple[Device, ...]:
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f"[{section}]: expected a table of name -> device")
    devices = []
    for name, entry in raw.items():
        where = f"[{section}.{name}]"
        if isinstance(entry, str):
            entry = {"url": entry}
        if not isinstance(entry, dict) or not isinstance(entry.get("url"), str):
            raise ConfigError(f"{where}: expected a table with a string 'url'")
        unknown = sorted(set(entry) - ({"url", "model"} if robots else {"url"}))
        if unknown:
            raise ConfigError(f"{where}.{unknown[0]}: unknown key")
        model = entry.get("model", "ur5e") if robots else None
        if robots and model not in _ROBOT_MODELS:
            raise ConfigError(f"{where}.model: expected one of {list(_ROBOT_MODELS)}")
        devices.append(Device(name, entry["url"], model))
    return tuple(devices)


def _motion(raw: Any) -> MotionLimits:
    if not isinstance(raw, dict):
        raise ConfigError("[motion]: expected a table")
    defaults = MotionLimits()
    values: dict[str, Any] = {}
    for key, value in raw.items():
        where = f"[motion].{key}"
        if not hasattr(defaults, key):
            raise ConfigError(f"{where}: unknown key")
        if isinstance(getattr(defaults, key), tuple):
            if (
                not isinstance(value, list)
                or len(value) != 3
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
            ):
                raise ConfigError(f"{where}: expected 3 numbers, got {value!r}")
            values[key] = tuple(float(x) for x in value)
        else:
            values[key] = _coerce("solve_timeout_s", value, where)  # a positive float, as that one
    return MotionLimits(**{**dataclasses.asdict(defaults), **values})


def load_settings(
    path: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    **overrides: Any,
) -> Settings:
    """Settings from the TOML file (``path``, else ``$MOTIONCAL_CONFIG``, else none),
    then the ``MOTIONCAL_*`` environment variables, then ``overrides`` (command-line
    flags; ``None`` values are ignored)."""
    env = os.environ if env is None else env
    path = path or env.get(CONFIG_ENV) or None
    values: dict[str, Any] = {}
    if path is not None:
        path = Path(path).expanduser()
        try:
            raw = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from None
        values["config_file"] = path
        for section, content in raw.items():
            if section in _SECTIONS:
                if not isinstance(content, dict):
                    raise ConfigError(f"{path}: [{section}]: expected a table")
                for key, value in content.items():
                    if key not in _SECTIONS[section]:
                        raise ConfigError(f"{path}: [{section}].{key}: unknown key")
                    values[key] = _coerce(key, value, f"{path}: [{section}].{key}")
            elif section == "motion":
                values["motion"] = _motion(content)
            elif section in ("robots", "cameras"):
                values[section] = _devices(content, section, section == "robots")
            else:
                raise ConfigError(f"{path}: [{section}]: unknown section")
        if "token" in values:
            values["token_source"] = "config"
    for keys in _SECTIONS.values():
        for key in keys:
            name = ENV_PREFIX + key.upper()
            if env.get(name):
                values[key] = _coerce(key, env[name], f"env {name}")
                if key == "token":
                    values["token_source"] = "env"
    for key, value in overrides.items():
        if value is not None:
            values[key] = Path(value).expanduser() if key == "data_dir" else value
    if not 0 <= values.get("port", 0) <= MAX_PORT:
        raise ConfigError(f"port: expected 0..{MAX_PORT}, got {values['port']}")
    return Settings(**values)


def with_saved_token(settings: Settings) -> Settings:
    """The settings with the token saved in the data directory, if none is configured."""
    if settings.token:
        return settings
    try:
        token = (settings.data_dir / TOKEN_FILE).read_text(encoding="utf-8").strip()
    except OSError:
        return settings
    return dataclasses.replace(settings, token=token, token_source="file") if token else settings


def ensure_token(settings: Settings) -> tuple[Settings, bool]:
    """The settings with a token: the configured one, else the one saved in the data
    directory, else a new one saved there (mode 0600). The flag says it was generated."""
    settings = with_saved_token(settings)
    if settings.token:
        return settings, False
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(settings.data_dir / TOKEN_FILE, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    return dataclasses.replace(settings, token=token, token_source="generated"), True
