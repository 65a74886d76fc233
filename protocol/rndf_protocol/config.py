"""Service configuration: TOML files loaded into frozen dataclasses, errors naming the field.

    cfg = load_config(DescriptorConfig, "services/descriptor/config.toml", overrides={"device": "cpu"})

Environment variables `RNDF_<SERVICE>_<FIELD>` override file values, so the launcher and
compose configure a service the same way.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

C = TypeVar("C")


@dataclass(frozen=True)
class ServiceConfig:
    """Fields every service has; services subclass it with their own."""

    workers: int = 2

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"{type(self).__name__}.workers: must be at least 1, got {self.workers}")


class ConfigError(ValueError):
    pass


def _coerce(cls_name: str, name: str, tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, __import__("types").UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None or value == "":
            return None
        tp = args[0]
        origin = typing.get_origin(tp)
    if origin in (tuple, list):
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{cls_name}.{name}: expected a list, got {value!r}")
        (item,) = typing.get_args(tp)[:1] or (str,)
        return tuple(_coerce(cls_name, f"{name}[{i}]", item, v) for i, v in enumerate(value))
    if tp is bool:
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "0", "false", "no"):
            return value.lower() in ("1", "true", "yes")
        if not isinstance(value, bool):
            raise ConfigError(f"{cls_name}.{name}: expected true/false, got {value!r}")
        return value
    if tp in (int, float):
        try:
            if isinstance(value, bool):
                raise ValueError
            return tp(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{cls_name}.{name}: expected {tp.__name__}, got {value!r}") from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{cls_name}.{name}: expected a string, got {value!r}")
        return value
    if tp is Path:
        return Path(value)
    return value


def load_config(cls: type[C], path: str | Path | None = None, env_prefix: str | None = None, overrides: dict | None = None) -> C:
    values: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        try:
            values.update(tomllib.loads(path.read_text()))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown field(s) {sorted(unknown)} in {path}; known: {sorted(names)}")
    if env_prefix:
        for name in names:
            env = os.environ.get(f"{env_prefix}_{name}".upper())
            if env is not None:
                values[name] = env
    values.update(overrides or {})
    kwargs = {k: _coerce(cls.__name__, k, hints[k], v) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None


def load_service_config(cls: type[C], service: str, default_path: Path, argv: list[str] | None = None) -> C:
    """A service's config: `--config PATH` (default: the file shipped beside the service), then
    `RNDF_<SERVICE>_<FIELD>` environment variables; also sets up the structured log."""

    from rndf_protocol.logs import setup_logging

    parser = argparse.ArgumentParser(prog=f"rndf-{service}")
    parser.add_argument("--config", type=Path, default=default_path)
    args = parser.parse_args(argv)
    setup_logging(service)
    return load_config(cls, args.config, env_prefix=f"RNDF_{service}")
