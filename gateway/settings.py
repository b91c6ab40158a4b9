"""The gateway's one settings model and its sources.

Precedence, lowest to highest: defaults < TOML file < ``STABPLAT_*`` environment < CLI flags.
Nested sections use ``__`` in environment names (``STABPLAT_SERIAL__BAUD=115200``).
The TOML file is the one ``--config`` (or ``STABPLAT_CONFIG_FILE``) names, default
``stabplat.toml`` in the working directory; ``PATCH /config`` writes its changes back to it.

This module reads and writes files only when asked; it opens no port and no socket.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
import tomllib
import typing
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

from gateway.models import WIRE_MAX_TARGET_DEG

__all__ = [
    "LOG_LEVELS",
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
    "config_file_path",
    "config_file_problem",
    "environment_problems",
    "endpoint_problem",
    "check_calibration",
    "parse_host_port",
    "write_toml",
    "persist_sections",
]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
MAX_LEVER_ARM_M = 10.0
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

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for endpoint in v:
            problem = endpoint_problem(endpoint)
            if problem:
                raise ValueError(problem)
        return v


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
        if v is not None and not all(0 < x <= MAX_LEVER_ARM_M for x in v):
            raise ValueError(
                f"every lever arm must be a distance in metres in (0, {MAX_LEVER_ARM_M:g}]"
            )
        return v


class CommandSettings(_Section):
    ack_timeout_s: float = Field(default=0.25, gt=0, le=10, description="wait for an ack")
    retries: int = Field(default=3, ge=0, le=20, description="resends before a command fails")
    heartbeat_hz: float = Field(
        default=10.0, gt=0, le=100, description="heartbeat rate to the board"
    )
    send_drift_correction: bool = Field(
        default=True,
        description="send the trusted drift estimate to the board (DriftCorrection) at drift_hz",
    )
    send_attitude_reference: bool = Field(
        default=True,
        description="re-anchor the board's attitude on the trusted estimate (AttitudeReference)",
    )
    send_gyro_calibration: bool = Field(
        default=True,
        description="send the trusted gyro scale/misalignment estimate to the board "
        "(GyroCalibration) at drift_hz",
    )
    attitude_reference_hz: float = Field(
        default=5.0, gt=0, le=50, description="attitude reference rate to the board"
    )
    reference_azimuth: bool = Field(
        default=False,
        description="the attitude reference anchors the azimuth too (else tilt only)",
    )


class AxisLimits(_Section):
    # Never wider than a SETPOINT frame can carry (gateway.models.WIRE_MAX_TARGET_DEG).
    min_deg: float = Field(ge=-WIRE_MAX_TARGET_DEG, le=WIRE_MAX_TARGET_DEG)
    max_deg: float = Field(ge=-WIRE_MAX_TARGET_DEG, le=WIRE_MAX_TARGET_DEG)
    max_rate_dps: float = Field(gt=0, le=WIRE_MAX_TARGET_DEG)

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

    @field_validator("log_level")
    @classmethod
    def _log_level(cls, v: str) -> str:
        if v.upper() not in LOG_LEVELS:
            raise ValueError(f"unknown log level {v!r}; choose from {', '.join(LOG_LEVELS)}")
        return v.upper()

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

            # CalibrationError is a ValueError: reported as invalid
            check_calibration(Calibration.from_dict(v).to_dict())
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

    @model_validator(mode="after")
    def _nameable(self) -> GatewaySettings:
        _ = self.device_name  # a port no name can be derived from is refused now, not at run
        return self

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
        path, _ = config_file_path(init_kwargs)
        toml = TomlConfigSettingsSource(settings_cls, toml_file=path)
        return (init_settings, env_settings, toml)


def _port_device_name(port: str) -> str:
    """A name a person recognises for ``port`` (docs/gateway.md, "Device name"): a path's last
    component (``ttyUSB0``, a ``/dev/serial/by-id/`` name), with its directory in front when it
    is a bare number (a pty's ``/dev/pts/3`` is ``pts-3``); a URL's scheme and address
    (``socket-127.0.0.1_5000``). Raises ``ValueError`` asking for ``--device`` when the result
    holds no letter."""
    scheme, sep, rest = port.partition("://")
    if sep:
        name = f"{scheme}-{rest.strip('/')}" if rest.strip("/") else scheme
    else:
        parts = [p for p in port.split("/") if p]
        name = parts[-1] if parts else ""
        if not any(ch.isalpha() for ch in name) and len(parts) > 1:
            name = f"{parts[-2]}-{name}"
    for ch in "/:*$?# ":
        name = name.replace(ch, "_")
    if not any(ch.isalpha() for ch in name):
        raise ValueError(
            f"cannot name the device after the port {port!r}: give it a name with --device NAME"
        )
    return name


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def config_file_path(
    cli: Mapping[str, Any] | None = None, environ: Mapping[str, str] | None = None
) -> tuple[Path, bool]:
    """The TOML file the settings are read from, and whether it was named explicitly."""
    env = os.environ if environ is None else environ
    named = (cli or {}).get("config_file") or env.get(CONFIG_FILE_ENV)
    return (Path(named), True) if named else (DEFAULT_CONFIG_FILE, False)


def config_file_problem(path: Path, *, must_exist: bool) -> str | None:
    """Why the TOML file at ``path`` cannot be used (one line), or ``None``.

    A missing file is fine unless it was named explicitly (``must_exist``): a typo in
    ``--config`` must not silently run on defaults.
    """
    if path.is_dir():
        return f"config file {path} is a directory, not a TOML file"
    if not path.exists():
        if must_exist:
            return f"config file {path} not found (create it, even empty, or leave out --config)"
        return None
    try:
        with path.open("rb") as fh:
            tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        return f"config file {path} is not valid TOML: {exc}"
    except RecursionError:
        return f"config file {path} is nested too deeply to read"
    except UnicodeDecodeError as exc:
        return f"config file {path} is not UTF-8 text: {exc.reason} at byte {exc.start}"
    except OSError as exc:
        return f"cannot read config file {path}: {exc.strerror or exc}"
    return None


def load_settings(
    cli: Mapping[str, Any] | None = None, *, require_config_file: bool = False
) -> GatewaySettings:
    """Settings from every source; ``cli`` holds the flags given (nested dicts per section).

    pydantic-settings merges the sources section by section, so ``--baud`` does not reset a
    port named in the TOML file. A config file that cannot be read raises ``ValueError`` with
    one line naming it; ``require_config_file`` makes a missing file named in ``cli`` (the
    ``--config`` flag) an error too (``stabplat run`` sets it). ``STABPLAT_CONFIG_FILE`` may
    name a file that does not exist yet: the container points it at an empty volume, and
    ``PATCH /config`` creates it.
    """
    path, _ = config_file_path(cli)
    named_by_flag = bool((cli or {}).get("config_file"))
    problem = config_file_problem(path, must_exist=require_config_file and named_by_flag)
    if problem:
        raise ValueError(problem)
    return GatewaySettings(**dict(cli or {}))


# --- checks with a message a user can act on --------------------------------------------------

# Protocols whose address is HOST:PORT (docs: zenoh.io "endpoints").
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#]+)(?:\?[^#]*)?(?:#.*)?$")
_ENDPOINT_EXAMPLE = "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447 or tcp/[::1]:7447"


def endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` is not a Zenoh endpoint (one line), or ``None``. Syntax only."""
    match = _ENDPOINT.match(endpoint)
    if match is None:
        return f"bad Zenoh endpoint {endpoint!r}: {_ENDPOINT_EXAMPLE}"
    if match["proto"] in _IP_PROTOCOLS:
        host, sep, port = match["addr"].rpartition(":")
        if not sep or not host or not port.isdigit() or int(port) > 65535:
            return f"bad Zenoh endpoint {endpoint!r}: {match['proto']} needs HOST:PORT, " + (
                _ENDPOINT_EXAMPLE.removeprefix("expected PROTOCOL/ADDRESS, ")
            )
    return None


def check_calibration(data: Mapping[str, Any]) -> None:
    """Refuse a calibration no real sensor has (``ValueError`` naming the field).

    ``data`` is the complete ``Calibration.to_dict`` form. The bounds are wide (scales within
    a factor of ten of nominal, biases inside the ADC's range, misalignment entries within ±2)
    and only keep out values that make the estimator's arithmetic overflow.
    """
    from protocol import raw
    from protocol.calibration import ACC_NOMINAL_SCALE, GYRO_NOMINAL_SCALE

    def check(name: str, values: Any, lo: float, hi: float, unit: str, *, magnitude: bool) -> None:
        flat = (
            [v for row in values for v in row]
            if values and isinstance(values[0], list)
            else (list(values))
        )
        for i, v in enumerate(flat):
            x = abs(v) if magnitude else v
            if not (math.isfinite(x) and lo <= x <= hi):
                what = "a magnitude" if magnitude else "a value"
                raise ValueError(
                    f"calibration.{name}[{i}] = {v:g} is not plausible: expected {what} in "
                    f"[{lo:g}, {hi:g}] {unit}"
                )

    gyro, acc = data["gyro"], data["acc"]
    g0, a0 = GYRO_NOMINAL_SCALE, ACC_NOMINAL_SCALE
    check("gyro.scale", gyro["scale"], g0 / 10, g0 * 10, "rad/s per code", magnitude=True)
    check("gyro.bias", gyro["bias"], 0.0, raw.ADC_MAX_CODE, "codes", magnitude=False)
    check("gyro.misalignment", gyro["misalignment"], 0.0, 2.0, "", magnitude=True)
    check("acc.scale", acc["scale"], a0 / 10, a0 * 10, "m/s² per code", magnitude=True)
    check("acc.bias", acc["bias"], 0.0, raw.ADC_MAX_CODE, "codes", magnitude=False)
    check("acc.misalignment", acc["misalignment"], 0.0, 2.0, "", magnitude=True)
    counts = raw.ENCODER_COUNTS_PER_REV
    check("encoder.offset", data["encoder"]["offset"], 0.0, counts, "counts", magnitude=True)
    check("lever_arm_m", data["lever_arm_m"], 1e-3, MAX_LEVER_ARM_M, "m", magnitude=False)


def _is_structured(annotation: Any) -> bool:
    """A field pydantic-settings reads from the environment as JSON (list, tuple, dict, model)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return True
    origin = typing.get_origin(annotation)
    if origin in (list, tuple, dict, set):
        return True
    return any(_is_structured(a) for a in typing.get_args(annotation) if a is not type(None))


def _env_fields(model: type[BaseModel], prefix: str) -> dict[str, bool]:
    """Every environment name the settings read, mapped to "its value is JSON"."""
    out: dict[str, bool] = {}
    for name, field in model.model_fields.items():
        env = f"{prefix}{name.upper()}"
        annotation = field.annotation
        out[env] = _is_structured(annotation)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            out.update(_env_fields(annotation, env + "__"))
    return out


_JSON_EXAMPLES = {
    "STABPLAT_ZENOH__CONNECT": "'[\"tcp/10.0.0.2:7447\"]'",
    "STABPLAT_ZENOH__LISTEN": "'[\"tcp/0.0.0.0:7447\"]'",
    "STABPLAT_GEOMETRY__LEVER_ARM_M": "'[0.1, 0.1, 0.1]'",
}


def environment_problems(
    environ: Mapping[str, str] | None = None,
) -> tuple[list[str], dict[str, str]]:
    """``(errors, unknown)`` about the ``STABPLAT_*`` variables, one line each.

    An error: a variable whose value must be JSON (a list, a table) and is not; it names the
    variable and the form expected. ``unknown``: variable name -> warning, for each
    ``STABPLAT_*`` variable no setting reads (a misspelling, most likely), with the closest
    known name. (Inside a section, pydantic refuses such a name as an extra input; at the top
    level it is ignored, so the warning is all the user gets.)
    """
    env = os.environ if environ is None else environ
    known = _env_fields(GatewaySettings, "STABPLAT_")
    errors: list[str] = []
    unknown: dict[str, str] = {}
    for name in sorted(env):
        if not name.upper().startswith("STABPLAT_"):
            continue
        key = name.upper()
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]}?" if close else ""
            unknown[key] = f"environment variable {name} is not a stabplat setting{hint}"
            continue
        if known[key]:
            try:
                json.loads(env[name])
            except ValueError as exc:
                example = _JSON_EXAMPLES.get(key, "JSON, e.g. '[...]' or '{...}'")
                shown = env[name] if len(env[name]) <= 80 else env[name][:79] + "…"
                errors.append(
                    f"{name} must be JSON ({exc.args[0].split(':')[0]}): got {shown!r}; "
                    f"expected e.g. {name}={example}"
                )
    return errors, unknown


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
