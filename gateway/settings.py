"""The gateway's one settings model and its sources.

Precedence, lowest to highest: defaults < TOML file < ``STABPLAT_*`` environment < CLI flags.
Nested sections use ``__`` in environment names (``STABPLAT_SERIAL__BAUD=115200``).
The TOML file is the one ``--config`` (or ``STABPLAT_CONFIG_FILE``) names, default
``stabplat.toml`` in the working directory; ``PATCH /config`` writes its changes back to it.

This module reads and writes files only when asked; it opens no port and no socket.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    InitSettingsSource,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

__all__ = [
    "DEFAULT_CONFIG_FILE",
    "DEFAULT_ZENOH_ENDPOINT",
    "RUNTIME_SECTIONS",
    "GatewaySettings",
    "SerialSettings",
    "SimulatorSettings",
    "RecordSettings",
    "ZenohSettings",
    "HttpSettings",
    "PublishSettings",
    "EstimatorSettings",
    "GeometrySettings",
    "CommandSettings",
    "AxisLimits",
    "LimitSettings",
    "HealthSettings",
    "SecuritySettings",
    "load_settings",
    "parse_host_port",
    "write_toml",
    "persist_sections",
]

DEFAULT_CONFIG_FILE = Path("stabplat.toml")
DEFAULT_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"
CONFIG_FILE_ENV = "STABPLAT_CONFIG_FILE"

# Sections PATCH /config may change while running (the rest need a restart).
RUNTIME_SECTIONS = (
    "publish",
    "estimator",
    "geometry",
    "calibration",
    "commands",
    "limits",
    "health",
)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class SerialSettings(_Section):
    port: str | None = Field(
        default=None,
        description=(
            "serial port, pyserial URL (socket://host:port) or replay:FILE[?speed=X]; "
            "none: simulator"
        ),
    )
    baud: int = Field(default=2_000_000, gt=0, description="baud rate (8N1)")
    exclusive: bool = Field(default=True, description="open the port exclusively")
    read_timeout_s: float = Field(default=0.02, gt=0, le=1.0, description="read timeout per call")
    reconnect_min_s: float = Field(default=0.1, gt=0, description="first reconnect delay")
    reconnect_max_s: float = Field(default=2.0, gt=0, description="longest reconnect delay")


class SimulatorSettings(_Section):
    scenario: str = Field(default="ship", description="built-in simulator scenario")
    seed: int = Field(default=0, description="simulator random seed")
    rate_hz: int = Field(default=5000, gt=0, description="simulated board sample rate")
    batch: int = Field(default=10, gt=0, description="samples per telemetry frame")


class RecordSettings(_Section):
    file: Path | None = Field(
        default=None, description="record the raw received bytes to this file (none: off)"
    )
    max_bytes: int = Field(
        default=0, ge=0, description="start a new part at this size (0: no limit)"
    )
    keep: int = Field(
        default=5, ge=0, le=1000, description="rotated parts kept (FILE.1 newest ... FILE.N)"
    )
    queue_reads: int = Field(
        default=4096, ge=16, le=1_000_000, description="recorder queue bound (reads); full: drop"
    )


class ZenohSettings(_Section):
    mode: Literal["router", "peer", "client"] = Field(
        default="router",
        description="Zenoh session mode (router: other apps connect to it directly)",
    )
    listen: list[str] = Field(
        default_factory=lambda: [DEFAULT_ZENOH_ENDPOINT], description="endpoints to listen on"
    )
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to")
    config_file: Path | None = Field(
        default=None, description="Zenoh JSON5 config used as the base"
    )
    multicast_scouting: bool = Field(
        default=False, description="multicast scouting (off: loopback only)"
    )


class HttpSettings(_Section):
    host: str = Field(default="127.0.0.1", description="REST bind address")
    port: int = Field(default=8000, ge=0, le=65535, description="REST port")
    token: SecretStr | None = Field(default=None, description="bearer token for mutating requests")


class PublishSettings(_Section):
    attitude_hz: float = Field(default=100.0, gt=0, le=1000, description="attitude publish rate")
    imu: bool = Field(default=True, description="publish calibrated samples on imu")
    servo_hz: float = Field(default=50.0, gt=0, le=1000, description="servo publish rate")
    drift_hz: float = Field(default=1.0, gt=0, le=100, description="drift publish rate")
    health_hz: float = Field(default=1.0, gt=0, le=100, description="health and stats publish rate")
    queue_size: int = Field(default=512, ge=8, le=100_000, description="per-publisher queue bound")


class EstimatorSettings(_Section):
    method: str = Field(default="stabplat", description="estimator name (estimator.make_estimator)")
    latitude_deg: float = Field(default=30.0, ge=-90, le=90, description="site latitude")
    update_samples: int = Field(
        default=50, ge=1, le=5000, description="samples per estimator call (50: 10 ms at 5 kHz)"
    )

    @field_validator("method")
    @classmethod
    def _known_method(cls, v: str) -> str:
        try:
            from estimator import METHODS
        except ImportError:  # the estimator package decides at start-up
            return v
        if v not in METHODS:
            raise ValueError(f"unknown estimator {v!r}; choose from {', '.join(METHODS)}")
        return v


class GeometrySettings(_Section):
    lever_arm_m: tuple[float, float, float] | None = Field(
        default=None, description="accelerometer pair distances L1, L2, L3 (none: nominal)"
    )

    @field_validator("lever_arm_m")
    @classmethod
    def _positive(cls, v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if v is not None and not all(x > 0 and math.isfinite(x) for x in v):
            raise ValueError("every lever arm must be a positive finite distance in metres")
        return v


class CommandSettings(_Section):
    ack_timeout_s: float = Field(default=0.25, gt=0, le=10, description="wait for an ack")
    retries: int = Field(default=3, ge=0, le=20, description="resends before a command fails")
    heartbeat_hz: float = Field(
        default=10.0, gt=0, le=100, description="heartbeat rate to the board"
    )
    send_drift_correction: bool = Field(
        default=False,
        description="send the drift estimate to the board (DriftCorrection) at drift_hz",
    )


class AxisLimits(_Section):
    min_deg: float
    max_deg: float
    max_rate_dps: float = Field(gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> AxisLimits:
        if not self.min_deg < self.max_deg:
            raise ValueError("min_deg must be below max_deg")
        return self


class LimitSettings(_Section):
    """Setpoint limits per axis (board defaults: roll and pitch ±45°, azimuth free, 3 rad/s)."""

    roll: AxisLimits = Field(
        default=AxisLimits(min_deg=-45.0, max_deg=45.0, max_rate_dps=171.0),
        description="roll setpoint limits: angle range (deg), rate (deg/s)",
    )
    pitch: AxisLimits = Field(
        default=AxisLimits(min_deg=-45.0, max_deg=45.0, max_rate_dps=171.0),
        description="pitch setpoint limits",
    )
    azimuth: AxisLimits = Field(
        default=AxisLimits(min_deg=-180.0, max_deg=180.0, max_rate_dps=171.0),
        description="azimuth setpoint limits (the table turns freely; angles are ±180)",
    )


class HealthSettings(_Section):
    max_frame_age_s: float = Field(default=0.5, gt=0, description="older last frame: unhealthy")
    max_crc_errors_per_s: float = Field(default=50.0, ge=0, description="more: unhealthy")
    max_lost_frames_per_s: float = Field(default=50.0, ge=0, description="more: unhealthy")


class SecuritySettings(_Section):
    """Who may command, publish and read, on REST and Zenoh alike (docs/security.md)."""

    mode: Literal["open", "token", "tls"] = Field(
        default="open",
        description=(
            "open: no Zenoh authentication; token: Zenoh user/password and access control; "
            "tls: mutual TLS (subjects are certificate common names) and access control"
        ),
    )
    operators: list[str] = Field(
        default_factory=lambda: ["operator"],
        min_length=1,
        description="subjects (user names or certificate common names) that may command",
    )
    readers: list[str] = Field(
        default_factory=lambda: ["reader"],
        description="subjects that may read (operators may read too)",
    )
    gateway_subject: str = Field(
        default="gateway", description="the gateway's own subject (user name or common name)"
    )
    routers: list[str] = Field(
        default_factory=lambda: ["router"],
        description="subjects of the Zenoh routers the gateway trusts as it trusts itself",
    )
    gateway_password: SecretStr | None = Field(
        default=None, description="the gateway's Zenoh password when it connects to a router"
    )
    read_token: SecretStr | None = Field(
        default=None,
        description="bearer token for the GET endpoints; the Zenoh password of the first reader",
    )
    users_file: Path | None = Field(
        default=None,
        description="Zenoh user:password dictionary (none: made from the tokens)",
    )
    ca_file: Path | None = Field(default=None, description="CA certificate (PEM) that signs peers")
    cert_file: Path | None = Field(
        default=None, description="the gateway's certificate (PEM), for Zenoh TLS and HTTPS"
    )
    key_file: Path | None = Field(default=None, description="the gateway's private key (PEM)")
    cors_origins: list[str] = Field(
        default_factory=list, description="origins allowed by CORS (empty: CORS off)"
    )
    max_body_bytes: int = Field(
        default=65536, ge=1024, le=16 * 1024 * 1024, description="larger request bodies: 413"
    )

    @field_validator("operators", "readers", "routers")
    @classmethod
    def _subjects(cls, v: list[str]) -> list[str]:
        if any(not s or ":" in s or s != s.strip() for s in v):
            raise ValueError("a subject is a non-empty name without ':' or surrounding spaces")
        return v


class GatewaySettings(BaseSettings):
    """Everything the gateway can be told; see the table in docs/gateway.md."""

    model_config = SettingsConfigDict(
        env_prefix="STABPLAT_",
        env_nested_delimiter="__",
        extra="forbid",
        validate_assignment=True,
    )

    device: str | None = Field(
        default=None, description="device name in Zenoh keys (default: sim/port)"
    )
    config_file: Path = Field(default=DEFAULT_CONFIG_FILE, description="TOML file read and written")
    log_level: str = Field(default="INFO", description="logging level")
    serial: SerialSettings = Field(default_factory=SerialSettings)
    simulator: SimulatorSettings = Field(default_factory=SimulatorSettings)
    record: RecordSettings = Field(default_factory=RecordSettings)
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    http: HttpSettings = Field(default_factory=HttpSettings)
    publish: PublishSettings = Field(default_factory=PublishSettings)
    estimator: EstimatorSettings = Field(default_factory=EstimatorSettings)
    geometry: GeometrySettings = Field(default_factory=GeometrySettings)
    calibration: dict[str, Any] | None = Field(
        default=None,
        description="sensor calibration (protocol.calibration.Calibration.to_dict form)",
    )

    @field_validator("calibration")
    @classmethod
    def _calibration(cls, v: dict[str, Any] | None) -> dict[str, Any] | None:
        if v is not None:
            from protocol.calibration import Calibration

            Calibration.from_dict(v)  # CalibrationError is a ValueError: reported as invalid
        return v

    commands: CommandSettings = Field(default_factory=CommandSettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    health: HealthSettings = Field(default_factory=HealthSettings)
    security: SecuritySettings = Field(default_factory=SecuritySettings)

    @field_validator("device")
    @classmethod
    def _device_name(cls, v: str | None) -> str | None:
        if v is not None and (not v or any(c in v for c in "/*$?# ")):
            raise ValueError(
                "device must be a non-empty Zenoh key chunk without / * $ ? # or space"
            )
        return v

    @property
    def device_name(self) -> str:
        """The name under ``stabplat/<device>/``: configured, else ``sim`` or the port's name."""
        if self.device:
            return self.device
        port = self.serial.port
        if port is None:
            return "sim"
        if port.startswith("replay:"):  # the recording's file name, without its suffix
            return _port_device_name(Path(port[len("replay:") :].partition("?")[0]).stem)
        return _port_device_name(port)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # First listed wins: CLI (init kwargs) > environment > TOML file > defaults.
        init_kwargs = (
            init_settings.init_kwargs if isinstance(init_settings, InitSettingsSource) else {}
        )
        path = (
            init_kwargs.get("config_file") or os.environ.get(CONFIG_FILE_ENV) or DEFAULT_CONFIG_FILE
        )
        toml = TomlConfigSettingsSource(settings_cls, toml_file=Path(path))
        return (init_settings, env_settings, toml)


def _port_device_name(port: str) -> str:
    name = port.rstrip("/").rsplit("/", 1)[-1] or "serial"
    for ch in ":*$?# ":
        name = name.replace(ch, "_")
    return name


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def load_settings(cli: Mapping[str, Any] | None = None) -> GatewaySettings:
    """Settings from every source; ``cli`` holds the flags given (nested dicts per section).

    pydantic-settings merges the sources section by section, so ``--baud`` does not reset a
    port named in the TOML file.
    """
    return GatewaySettings(**dict(cli or {}))


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (IPv6 as ``[::1]:8000``) into its parts."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    host = host.strip("[]") or "127.0.0.1"
    return host, int(port)


# --- persistence ------------------------------------------------------------------------------


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError("TOML cannot hold a non-finite number here")
        return repr(value)
    if isinstance(value, str | Path):
        escaped = str(value).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def write_toml(data: Mapping[str, Any]) -> str:
    """A TOML document for nested dicts of scalars and lists (``None`` values are left out)."""
    lines: list[str] = []

    def table(prefix: str, mapping: Mapping[str, Any]) -> None:
        scalars = [
            (k, v) for k, v in mapping.items() if v is not None and not isinstance(v, Mapping)
        ]
        subtables = [(k, v) for k, v in mapping.items() if isinstance(v, Mapping)]
        if prefix and (scalars or not subtables):
            lines.append(f"\n[{prefix}]")
        for key, value in scalars:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
        for key, value in subtables:
            table(f"{prefix}.{_toml_key(key)}" if prefix else _toml_key(key), value)

    table("", data)
    return "\n".join(lines).lstrip("\n") + "\n"


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else _toml_value(key)


def persist_sections(path: Path, sections: Mapping[str, Any]) -> None:
    """Merge ``sections`` into the TOML file at ``path`` (created if absent), atomically."""
    existing: dict[str, Any] = {}
    if path.exists():
        with path.open("rb") as fh:
            existing = tomllib.load(fh)
    merged = _deep_merge(existing, sections)
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(
        "# stabplat gateway configuration (written by PATCH /config; edit freely)\n"
        + write_toml(merged),
        encoding="utf-8",
    )
    os.replace(tmp, path)


# --- documentation ------------------------------------------------------------------------------

_CLI_FLAGS = {
    "config_file": "--config",
    "device": "--device",
    "log_level": "--log-level",
    "serial.port": "--port",
    "serial.baud": "--baud",
    "record.file": "--record",
    "http.host": "--http HOST:PORT",
    "http.port": "--http HOST:PORT",
    "http.token": "--token",
    "zenoh.listen": "--zenoh-listen",
    "zenoh.connect": "--zenoh-connect",
    "zenoh.config_file": "--zenoh-config",
    "security.mode": "--security",
    "security.read_token": "--read-token",
    "security.cert_file": "--cert",
    "security.key_file": "--key",
    "security.ca_file": "--ca",
}


def _default_text(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, SecretStr):
        return "none"
    if isinstance(value, BaseModel):
        return "; ".join(f"{k}={_default_text(v)}" for k, v in value.model_dump().items())
    if isinstance(value, list | tuple):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return str(value)


def settings_table() -> str:
    """The configuration table (markdown) for docs/gateway.md and the README."""
    rows = [
        "| TOML key | environment variable | CLI flag | default | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    defaults = GatewaySettings.model_construct()
    for name, field in GatewaySettings.model_fields.items():
        value = (
            getattr(defaults, name)
            if name in ("calibration",)
            else field.get_default(call_default_factory=True)
        )
        if isinstance(value, _Section):
            for sub, subfield in type(value).model_fields.items():
                key = f"{name}.{sub}"
                nested = isinstance(getattr(value, sub), BaseModel)
                env = f"STABPLAT_{name.upper()}__{sub.upper()}" + (
                    "__MIN_DEG etc." if nested else ""
                )
                rows.append(
                    f"| `{key}` | `{env}` | "
                    f"{'`' + _CLI_FLAGS[key] + '`' if key in _CLI_FLAGS else ''} | "
                    f"`{_default_text(getattr(value, sub))}` | {subfield.description or ''} |"
                )
        else:
            flag = _CLI_FLAGS.get(name, "")
            rows.append(
                f"| `{name}` | `STABPLAT_{name.upper()}` | {'`' + flag + '`' if flag else ''} | "
                f"`{_default_text(value)}` | {field.description or ''} |"
            )
    return "\n".join(rows) + "\n"
