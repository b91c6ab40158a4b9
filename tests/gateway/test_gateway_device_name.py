"""The device name in ``stabplat/<device>/...`` when none is configured: one a person
recognises, derived from the port, or a refusal that asks for ``--device``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from pydantic import ValidationError

from gateway.cli import main
from gateway.settings import load_settings


def _name(tmp_path: Path, port: str) -> str:
    return load_settings({"config_file": str(tmp_path / "a.toml"),
                          "serial": {"port": port}}).device_name


def test_a_pty_is_named_after_its_directory_and_number(tmp_path: Path) -> None:
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)  # /dev/pts/N: what `stabplat sim --pty` prints
        assert _name(tmp_path, path) == f"pts-{Path(path).name}"
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize(
    ("port", "name"),
    [
        ("/dev/ttyUSB0", "ttyUSB0"),
        ("/dev/serial/by-id/usb-FTDI_FT232R_USB_UART_A10K-if00-port0",
         "usb-FTDI_FT232R_USB_UART_A10K-if00-port0"),
        ("/dev/pts/12", "pts-12"),
        ("socket://127.0.0.1:5000", "socket-127.0.0.1_5000"),
        ("rfc2217://lab-adapter:4000", "rfc2217-lab-adapter_4000"),
        ("replay:/data/mast1.stabrec?speed=2", "mast1"),
    ],
)
def test_names_derived_from_ports(tmp_path: Path, port: str, name: str) -> None:
    assert _name(tmp_path, port) == name


def test_a_port_without_a_recognisable_name_is_refused_with_the_remedy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValidationError, match="--device"):
        _name(tmp_path, "/0")
    settings = load_settings({"config_file": str(tmp_path / "a.toml"), "device": "mast1",
                              "serial": {"port": "/0"}})
    assert settings.device_name == "mast1"  # --device is the way out
    (tmp_path / "a.toml").write_text("")  # an explicit --config must exist
    assert main(["run", "--port", "/0", "--config", str(tmp_path / "a.toml")]) == 2
    assert "--device NAME" in capsys.readouterr().err
