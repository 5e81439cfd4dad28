"""The service's configuration: one TOML file, overridden by environment variables.

Layout of the file (every key optional)::

    [server]
    host = "127.0.0.1"          # bind address; loopback by default
    port = 8321
    data_dir = "/var/lib/motioncal"

    [store]
    database_url = "postgresql://motioncal@db.plant/motioncal"  # unset: SQLite in data_dir
    cell = "cell-3"             # this service's cell on a shared database (default: host name)

    [auth]
    token = "..."               # or env MOTIONCAL_TOKEN; generated on first start if none
    open_reads = false          # true: GET endpoints need no token
    allowed_hosts = "localhost,127.0.0.1,::1"   # Host headers answered (and the bind address)

    [limits]
    max_body_bytes = 8388608    # request bodies larger than this: 413
    max_points = 20000          # image points per solve request: more is 413
    solve_timeout_s = 30.0      # a solve that takes longer: 504 (its worker is killed)
    solve_workers = 2           # solver worker processes (default: the usable CPUs, at most 8;
                                # 0: solve in a thread, no kill)
    device_probe_timeout_s = 3.0

    [motion]                    # MotionLimits (bounds: planner.limits), for every routine
    max_speed = 0.1
    max_acceleration = 0.5
    workspace_min = [-0.9, -0.9, -0.2]
    workspace_max = [0.9, 0.9, 1.2]

    [robots.cell]               # name -> device URL for service.registry (and the UR model)
    url = "ur://192.168.1.10"
    model = "ur5e"

    [cameras.oak]
    url = "oak://"

Every scalar key can be overridden by ``MOTIONCAL_<KEY>`` (``MOTIONCAL_PORT``,
``MOTIONCAL_TOKEN``, ``MOTIONCAL_OPEN_READS``...); ``MOTIONCAL_CONFIG`` names
the file. Clients name configured devices; no endpoint takes a device URL,
a path or a command from the client.

Every setting is declared once, as a field of :class:`Settings`: its type and
default are the field's, its file table, its bound and its command-line flag
(``motioncal serve``) the field's :class:`Setting`. :func:`load_settings` is the
only reader of the file and the environment; the app gets the result injected
(``service.api.deps``) and nothing reads a setting from a global.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import secrets
import socket
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from planner.kinematics import UR_MODELS
from planner.limits import MotionLimits
from service.store.postgres import redact_url
from solver.documents.plan_request import PlanError

ENV_PREFIX = "MOTIONCAL_"
CONFIG_ENV = "MOTIONCAL_CONFIG"
TOKEN_FILE = "token"
REDACTED = "***redacted***"
MAX_PORT = 65535


DEFAULT_ALLOWED_HOSTS = "localhost,127.0.0.1,::1"
"""Loopback names only: a page on another site that rebinds its DNS name to 127.0.0.1
still sends its own name as the Host header, and is refused (service.api.middleware)."""
DEFAULT_MAX_POINTS = 20_000
"""Image points per solve request (issue 12, finding 10: a 1.3 MB document held the only
worker for 60 s). An ``auto`` solve costs ~2-3 ms per point on one idle core (1,584
points 3.7 s; 20,000 points 64 s on this 2-core machine shared eight ways), so 20,000
points (a 0.9 MB document, 100 views of 200 points) is the most one request may ask;
the 1.3 MB document is a 413 before any solving."""
DEFAULT_SOLVE_TIMEOUT_S = 30.0
"""Time budget of one solve or plan: the usual ``auto`` solve takes 0.6-4 s, the largest
admitted document about 60 s only on a loaded machine; past 30 s the worker is killed
(a 504) and the next task in the queue gets it."""
MAX_DEFAULT_SOLVE_WORKERS = 8
"""Cap of the default worker count: each worker holds its own numpy/scipy (~100 MB
resident); past 8 the service's memory, not its CPUs, would be the limit."""


def default_solve_workers() -> int:
    """One solver process per CPU this process may run on, at most 8."""
    return max(1, min(len(os.sched_getaffinity(0)), MAX_DEFAULT_SOLVE_WORKERS))


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names the key and its source."""


class RefusedError(ValueError):
    """A request that asks for what the configuration does not offer or allow;
    ``key`` is the path of the request's field (the HTTP app answers 422 naming it)."""

    def __init__(self, key: tuple[str, ...], message: str) -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class Device:
    """A configured robot or camera: its name (what clients ask for) and its registry URL."""

    name: str
    url: str
    model: str | None = None  # robots: the UR model the planner uses


def default_data_dir(env: Mapping[str, str] | None = None) -> Path:
    env = os.environ if env is None else env
    base = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "motioncal"


@dataclass(frozen=True)
class Setting:
    """The declaration of one scalar setting, beside its type and default (the field's).

    Its value comes from the file's ``[section]`` table, the environment variable
    ``MOTIONCAL_<NAME>``, or (``flag``) the command-line flag ``--<name>``, each
    overriding the one before. Integers are counts (>= 0) and floats durations or
    rates (> 0, finite); ``maximum`` bounds an integer further."""

    section: str
    help: str
    maximum: int | None = None
    flag: bool = False

    def env_var(self, name: str) -> str:
        return ENV_PREFIX + name.upper()


def _declare(section: str, help: str, **spec: Any) -> dict[str, Setting]:
    """A Settings field's metadata: its :class:`Setting`."""
    return {"setting": Setting(section, help, **spec)}


@dataclass(frozen=True)
class Settings:
    """The effective configuration (file, then environment, then command-line flags)."""

    host: str = field(default="127.0.0.1", metadata=_declare("server", "bind address", flag=True))
    port: int = field(
        default=8321, metadata=_declare("server", "port", maximum=MAX_PORT, flag=True)
    )
    data_dir: Path = field(
        default_factory=default_data_dir,
        metadata=_declare(
            "server",
            "where jobs and the database are kept (default $XDG_DATA_HOME/motioncal, "
            "else ~/.local/share/motioncal)",
            flag=True,
        ),
    )
    database_url: str | None = field(
        default=None,
        metadata=_declare("store", "PostgreSQL URL of a database cells share (unset: SQLite)"),
    )
    cell: str = field(
        default_factory=socket.gethostname,
        metadata=_declare("store", "this service's cell name on a shared database"),
    )
    token: str | None = field(
        default=None, metadata=_declare("auth", "the bearer token every write needs")
    )
    open_reads: bool = field(default=False, metadata=_declare("auth", "GET endpoints are open"))
    allowed_hosts: str = field(
        default=DEFAULT_ALLOWED_HOSTS,
        metadata=_declare("auth", "Host headers answered, comma-separated; * for any"),
    )
    max_body_bytes: int = field(
        default=8 * 1024 * 1024, metadata=_declare("limits", "request bodies over this: 413")
    )
    max_points: int = field(
        default=DEFAULT_MAX_POINTS,
        metadata=_declare("limits", "image points per solve over this: 413"),
    )
    solve_timeout_s: float = field(
        default=DEFAULT_SOLVE_TIMEOUT_S,
        metadata=_declare("limits", "a solve that takes longer: 504"),
    )
    solve_workers: int = field(
        default_factory=default_solve_workers,
        metadata=_declare("limits", "solver processes (0: a thread, no kill)"),
    )
    device_probe_timeout_s: float = field(
        default=3.0, metadata=_declare("limits", "how long GET /v1/devices waits for one")
    )
    token_source: str = "unset"  # "env", "config", "file", "generated", "unset"
    motion: MotionLimits = field(default_factory=MotionLimits)
    robots: tuple[Device, ...] = (Device("sim", "sim", "ur5e"),)
    cameras: tuple[Device, ...] = (Device("sim", "sim"),)
    config_file: Path | None = None

    def __post_init__(self) -> None:
        for name, spec in SETTINGS.items():
            _check_bound(name, spec, getattr(self, name))
        try:  # the bounds no configuration can leave, and a box that is a box
            self.motion.checked()
        except PlanError as exc:
            raise ConfigError(f"[motion].{exc.field}: {exc.reason}") from None

    def robot(self, name: str) -> Device | None:
        return next((d for d in self.robots if d.name == name), None)

    def camera(self, name: str) -> Device | None:
        return next((d for d in self.cameras if d.name == name), None)

    def device(self, kind: Literal["robot", "camera"], name: str | None) -> Device:
        """The configured robot or camera ``name`` (the first one when ``None``);
        :class:`RefusedError` otherwise."""
        devices = self.robots if kind == "robot" else self.cameras
        if not devices:
            raise RefusedError((kind,), f"no {kind} is configured")
        found = (self.robot(name) if kind == "robot" else self.camera(name)) if name else devices[0]
        if found is None:
            known = [d.name for d in devices]
            raise RefusedError((kind,), f"no configured {kind} {name!r} (configured: {known})")
        return found

    def capped_motion(self, speed: float | None, acceleration: float | None) -> tuple[float, float]:
        """The speed and acceleration a routine moves at: the ones asked for, else the
        configured caps; :class:`RefusedError` for one over its cap."""
        caps = self.motion
        for name, value, cap in (
            ("speed", speed, caps.max_speed),
            ("acceleration", acceleration, caps.max_acceleration),
        ):
            if value is not None and value > cap:
                raise RefusedError((name,), f"{value} is over the configured cap {cap}")
        return speed or caps.max_speed, acceleration or caps.max_acceleration

    @property
    def db_path(self) -> Path:
        return self.data_dir / "motioncal.db"

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    def redacted(self) -> dict[str, Any]:
        """The configuration as a JSON-ready dict, the token replaced by a marker."""
        return {
            "config_file": None if self.config_file is None else str(self.config_file),
            "server": {"host": self.host, "port": self.port, "data_dir": str(self.data_dir)},
            "store": {
                "database_url": self.database_url and redact_url(self.database_url),
                "cell": self.cell,
            },
            "auth": {
                "token": None if self.token is None else REDACTED,
                "token_source": self.token_source,
                "open_reads": self.open_reads,
                "allowed_hosts": self.allowed_hosts,
            },
            "limits": {k: getattr(self, k) for k in SECTIONS["limits"]},
            "motion": {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self.motion).items()
            },
            "robots": {d.name: {"url": d.url, "model": d.model} for d in self.robots},
            "cameras": {d.name: {"url": d.url} for d in self.cameras},
        }


SETTINGS: dict[str, Setting] = {
    f.name: f.metadata["setting"] for f in dataclasses.fields(Settings) if "setting" in f.metadata
}
"""Every scalar setting by name, in the order of the file's tables."""
SECTIONS: dict[str, tuple[str, ...]] = {
    section: tuple(name for name, spec in SETTINGS.items() if spec.section == section)
    for section in dict.fromkeys(spec.section for spec in SETTINGS.values())
}
"""The file's tables of scalar settings: ``server``, ``auth``, ``limits``."""
_KIND = {f.name: str(f.type).removesuffix(" | None") for f in dataclasses.fields(Settings)}


# --------------------------------------------------------------------------- values


def _parse_bool(value: Any, from_env: bool) -> bool:
    if from_env:
        low = value.strip().lower()
        if low not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
            raise ValueError
        return low in ("1", "true", "yes", "on")
    if not isinstance(value, bool):
        raise ValueError
    return value


def _parse_int(value: Any, from_env: bool) -> int:
    if isinstance(value, bool):
        raise ValueError
    number = int(value) if from_env or isinstance(value, int) else None
    if number is None or number < 0:
        raise ValueError
    return number


def _parse_float(value: Any, from_env: bool) -> float:
    if isinstance(value, bool):
        raise ValueError
    number = float(value)
    if not math.isfinite(number) or number <= 0:
        raise ValueError
    return number


def _parse_path(value: Any, from_env: bool) -> Path:
    if not isinstance(value, str) or not value:
        raise ValueError
    return Path(value).expanduser()


def _parse_str(value: Any, from_env: bool) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError
    return value


# type -> (a file or environment value to that type, what it expects)
_PARSERS: dict[str, tuple[Callable[[Any, bool], Any], str]] = {
    "bool": (_parse_bool, "true or false"),
    "int": (_parse_int, "a non-negative integer"),
    "float": (_parse_float, "a positive number"),
    "Path": (_parse_path, "a directory path"),
    "str": (_parse_str, "a non-empty string"),
}


def _coerce(kind: str, value: Any, where: str) -> Any:
    """A file or environment value (``where`` says which) to type ``kind``."""
    parse, expected = _PARSERS[kind]
    try:
        return parse(value, where.startswith("env ") and isinstance(value, str))
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected {expected}, got {value!r}") from None


def _check_bound(name: str, spec: Setting, value: Any) -> None:
    """Refuse a number outside its setting's bound, however it was given."""
    kind = _KIND[name]
    if kind not in ("int", "float") or value is None:
        return
    low_ok = value >= 0 if kind == "int" else math.isfinite(value) and value > 0
    if spec.maximum is not None and not (low_ok and value <= spec.maximum):
        raise ConfigError(f"{name}: expected 0..{spec.maximum}, got {value}")
    if not low_ok:
        raise ConfigError(f"{name}: expected {_PARSERS[kind][1]}, got {value!r}")


# --------------------------------------------------------------------------- sources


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
        if robots and model not in UR_MODELS:
            raise ConfigError(f"{where}.model: expected one of {list(UR_MODELS)}")
        devices.append(Device(name, entry["url"], model))
    return tuple(devices)


def _motion(raw: Any) -> MotionLimits:
    """The ``[motion]`` table: MotionLimits' numbers and 3-vectors (base frame, m), checked
    by :class:`Settings`."""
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
            values[key] = _coerce("float", value, where)
    return dataclasses.replace(defaults, **values)


def _from_file(path: Path) -> dict[str, Any]:
    """The Settings fields the TOML file at ``path`` sets."""
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    values: dict[str, Any] = {"config_file": path}
    for section, content in raw.items():
        if section in SECTIONS:
            if not isinstance(content, dict):
                raise ConfigError(f"{path}: [{section}]: expected a table")
            for key, value in content.items():
                if key not in SECTIONS[section]:
                    raise ConfigError(f"{path}: [{section}].{key}: unknown key")
                values[key] = _coerce(_KIND[key], value, f"{path}: [{section}].{key}")
        elif section == "motion":
            values["motion"] = _motion(content)
        elif section in ("robots", "cameras"):
            values[section] = _devices(content, section, section == "robots")
        else:
            raise ConfigError(f"{path}: [{section}]: unknown section")
    if "token" in values:
        values["token_source"] = "config"
    return values


def _from_env(env: Mapping[str, str]) -> dict[str, Any]:
    """The Settings fields the ``MOTIONCAL_*`` variables set (empty ones do not)."""
    values: dict[str, Any] = {}
    for name, spec in SETTINGS.items():
        var = spec.env_var(name)
        if env.get(var):
            values[name] = _coerce(_KIND[name], env[var], f"env {var}")
            if name == "token":
                values["token_source"] = "env"
    return values


def load_settings(
    path: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    **overrides: Any,
) -> Settings:
    """Settings from the TOML file (``path``, else ``$MOTIONCAL_CONFIG``, else none),
    then the ``MOTIONCAL_*`` environment variables, then ``overrides`` (command-line
    flags; ``None`` values are ignored). The one place that reads either source."""
    env = os.environ if env is None else env
    path = path or env.get(CONFIG_ENV) or None
    values: dict[str, Any] = {"data_dir": default_data_dir(env)}
    if path is not None:
        values.update(_from_file(Path(path).expanduser()))
    values.update(_from_env(env))
    for key, value in overrides.items():
        if value is not None:
            values[key] = Path(value).expanduser() if _KIND.get(key) == "Path" else value
    return Settings(**values)


def add_flags(parser: argparse.ArgumentParser) -> None:
    """The command-line flags of the settings that have one (``--host``, ``--port``...)."""
    for f in dataclasses.fields(Settings):
        spec = f.metadata.get("setting")
        if spec is None or not spec.flag:
            continue
        default = "" if f.default is dataclasses.MISSING else f" (default {f.default})"
        parser.add_argument(
            "--" + f.name.replace("_", "-"),
            type=int if _KIND[f.name] == "int" else str,
            help=spec.help + default,
        )


def flag_values(args: argparse.Namespace) -> dict[str, Any]:
    """The settings given on the command line (flags from :func:`add_flags`)."""
    return {name: getattr(args, name) for name, spec in SETTINGS.items() if spec.flag}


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
