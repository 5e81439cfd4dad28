"""``motioncal config show``: the effective configuration (file + environment), token redacted."""

from __future__ import annotations

import argparse
import json
from typing import Any

from service.commands.common import EXIT_OK, fail
from service.config import ConfigError, load_settings, with_saved_token


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="show the effective configuration")
    actions = p.add_subparsers(dest="config_action", required=True)
    show = actions.add_parser("show", help="print the effective configuration, token redacted")
    show.add_argument("--config", help="TOML configuration file (default $MOTIONCAL_CONFIG)")
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    show.set_defaults(func=run)


def to_toml(doc: dict[str, Any]) -> str:
    """Nested tables of scalars and arrays as TOML; unset values as comments."""
    lines: list[str] = []

    def table(name: str, content: dict[str, Any]) -> None:
        scalars = {k: v for k, v in content.items() if not isinstance(v, dict)}
        if scalars:
            lines.append(f"[{name}]")
            for key, value in scalars.items():
                lines.append(
                    f"# {key} = (unset)" if value is None else f"{key} = {json.dumps(value)}"
                )
            lines.append("")
        for key, value in content.items():
            if isinstance(value, dict):
                table(f"{name}.{key}", value)

    for name, content in doc.items():
        if isinstance(content, dict):
            table(name, content)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        settings = with_saved_token(load_settings(args.config))
    except ConfigError as exc:
        return fail(str(exc))
    doc = settings.redacted()
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        source = doc.pop("config_file")
        print(f"# effective configuration (file: {source or 'none'}, then MOTIONCAL_* variables)")
        print(to_toml(doc))
    return EXIT_OK
