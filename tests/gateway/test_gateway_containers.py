"""Static checks of docker/ (no engine runs here): hadolint and docker-compose config."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _tool(name: str) -> str:
    path = BIN / name
    if path.exists():
        return str(path)
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is not installed (pip install '.[test]')")
    return found


def test_dockerfile_passes_hadolint() -> None:
    result = subprocess.run(
        [_tool("hadolint"), "--failure-threshold", "error", str(ROOT / "docker" / "Dockerfile")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_dockerfile_shape() -> None:
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert "-slim" in text.split("FROM", 1)[1].splitlines()[0]
    assert "\nUSER " in text and "USER root" not in text
    assert "HEALTHCHECK" in text and "/health" in text


def test_compose_file_is_valid() -> None:
    result = subprocess.run(
        [_tool("docker-compose"), "-f", str(ROOT / "docker" / "compose.yaml"), "config", "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_compose_services() -> None:
    result = subprocess.run(
        [
            _tool("docker-compose"),
            "-f",
            str(ROOT / "docker" / "compose.yaml"),
            "config",
            "--format",
            "json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    import json

    services = json.loads(result.stdout)["services"]
    assert services["zenoh-router"]["image"].startswith("eclipse/zenoh")
    gateway = services["gateway"]
    assert "tcp/zenoh-router:7447" in gateway["environment"]["STABPLAT_ZENOH__CONNECT"]
    assert "depends_on" not in gateway  # start-up order must not matter
    assert "subscriber" in services
    assert "/dev/ttyUSB0" in (ROOT / "docker" / "compose.yaml").read_text()  # shown for hardware


def _compose_json(name: str) -> dict:  # type: ignore[type-arg]
    import json

    result = subprocess.run(
        [_tool("docker-compose"), "-f", str(ROOT / "docker" / name), "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)  # type: ignore[no-any-return]


def test_secure_compose_file_is_valid() -> None:
    result = subprocess.run(
        [
            _tool("docker-compose"),
            "-f",
            str(ROOT / "docker" / "compose.secure.yaml"),
            "config",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_secure_compose_services() -> None:
    """Router with TLS and access control, gateway and subscriber with their own credentials."""
    config = _compose_json("compose.secure.yaml")
    services = config["services"]
    router = services["zenoh-router"]
    assert router["image"].startswith("eclipse/zenoh")
    assert router["command"] == ["-c", "/etc/zenoh/router.json5"]
    assert [c["target"] for c in router["configs"]] == ["/etc/zenoh/router.json5"]
    assert config["configs"]["router-config"]["file"].endswith("docker/zenoh-router.json5")
    assert {s["source"] for s in router["secrets"]} == {"ca.pem", "router.pem", "router.key"}
    assert all(p["host_ip"] == "127.0.0.1" for p in router["ports"])
    gateway = services["gateway"]
    env = gateway["environment"]
    assert env["STABPLAT_SECURITY__MODE"] == "tls"
    assert env["STABPLAT_ZENOH__CONNECT"] == '["tls/zenoh-router:7447"]'
    assert "STABPLAT_HTTP__TOKEN" not in env  # the token is a secret, not configuration
    assert {s["source"] for s in gateway["secrets"]} >= {"gateway.key", "operator_token"}
    assert "https://localhost:8000/health" in " ".join(gateway["healthcheck"]["test"])
    assert "depends_on" not in gateway
    subscriber = services["subscriber"]
    assert "--cert" in subscriber["command"] and "tls/zenoh-router:7447" in subscriber["command"]
    assert "router.key" not in {s["source"] for s in subscriber["secrets"]}
    assert "secrets/" in (ROOT / "docker" / ".gitignore").read_text()
