"""The security settings: contradictions refuse the start, the generated Zenoh configuration,
the shipped router configuration, the lab certificates and the audit trail's sinks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import zenoh
from gateway_helpers import make_settings

from gateway import audit
from gateway.cli import main
from gateway.security import (
    Refusals,
    SecurityConfigError,
    access_control,
    certificate_common_name,
    check,
    make_lab_certificates,
    router_config,
    session_config,
    users_dictionary,
)
from gateway.settings import load_settings

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("lab")
    make_lab_certificates(path, {"gateway": [], "operator": []}, days=2)
    return path


def _tls(lab: Path, **security: Any) -> dict[str, Any]:
    return {
        "mode": "tls",
        "ca_file": str(lab / "ca.pem"),
        "cert_file": str(lab / "gateway.pem"),
        "key_file": str(lab / "gateway.key"),
        **security,
    }


def test_open_mode_with_a_token_warns_loudly(tmp_path: Path) -> None:
    warnings = check(make_settings(tmp_path, http={"token": "t"}))
    assert any("Zenoh is open" in w and "security.mode = token" in w for w in warnings)
    assert check(make_settings(tmp_path)) == []


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"security": {"mode": "token"}}, "operator credential"),
        (
            {"security": {"mode": "token", "users_file": "/nonexistent/users"}},
            "is not a file",
        ),
        (
            {
                "http": {"token": "t"},
                "security": {"mode": "token"},
                "zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"]},
            },
            "gateway_password",
        ),
        ({"security": {"mode": "tls"}}, "security.ca_file"),
    ],
)
def test_contradictions_refuse_to_start(
    tmp_path: Path, overrides: dict[str, Any], needle: str
) -> None:
    with pytest.raises(SecurityConfigError, match=needle):
        check(make_settings(tmp_path, **overrides))


def test_tls_mode_needs_tls_endpoints_and_the_gateways_own_name(tmp_path: Path, lab: Path) -> None:
    with pytest.raises(SecurityConfigError, match="only tls/ endpoints"):
        check(make_settings(tmp_path, security=_tls(lab)))  # make_settings listens on tcp/
    tls_listen = {"listen": ["tls/localhost:7447"]}
    assert (
        check(make_settings(tmp_path, zenoh=tls_listen, http={"token": "t"}, security=_tls(lab)))
        == []
    )
    with pytest.raises(SecurityConfigError, match="names 'gateway'"):
        check(make_settings(tmp_path, zenoh=tls_listen, security=_tls(lab, gateway_subject="gw2")))
    assert certificate_common_name(lab / "operator.pem") == "operator"


def test_a_given_zenoh_config_that_allows_by_default_is_refused(tmp_path: Path) -> None:
    given = tmp_path / "zenoh.json5"
    given.write_text(
        json.dumps({"access_control": {"enabled": True, "default_permission": "allow"}})
    )
    settings = make_settings(
        tmp_path, http={"token": "t"}, security={"mode": "token"}, zenoh={"config_file": str(given)}
    )
    with pytest.raises(SecurityConfigError, match="default_permission 'allow'"):
        check(settings)


def test_stabplat_run_refuses_a_contradiction_before_opening_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "none.toml").write_text("")  # an explicit --config must exist
    code = main(["run", "--config", str(tmp_path / "none.toml"), "--security", "token"])
    assert code == 2
    assert "refusing to start" in capsys.readouterr().err


def test_token_mode_session_config_and_dictionary(tmp_path: Path) -> None:
    settings = make_settings(
        tmp_path,
        device="mast1",
        http={"token": "ops"},
        security={"mode": "token", "read_token": "rd", "readers": ["viewer"]},
    )
    assert users_dictionary(settings) == "operator:ops\nviewer:rd\n"
    with session_config(settings) as config:
        usrpwd = json.loads(config.get_json("transport/auth/usrpwd"))
        dictionary = Path(usrpwd["dictionary_file"])
        assert dictionary.read_text() == "operator:ops\nviewer:rd\n"
        assert dictionary.stat().st_mode & 0o077 == 0  # readable by this user only
        acl = json.loads(config.get_json("access_control"))
    assert not dictionary.exists()  # gone once the session has opened
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}
    assert subjects == {
        "operators": ["operator"],
        "readers": ["viewer", "operator"],
        "gateway": ["gateway", "router"],
    }
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["command"]["key_exprs"] == ["stabplat/mast1/cmd/**"]
    assert rules["no-fake-results"]["permission"] == "deny"
    assert [r["id"] for r in access_control(settings)["rules"]] == list(rules)


def test_shipped_router_config_is_the_generated_one() -> None:
    """docker/zenoh-router.json5 is what `stabplat zenoh-router-config` prints for compose."""
    shipped = json.loads((ROOT / "docker" / "zenoh-router.json5").read_text())
    settings = load_settings(
        {"config_file": "/nonexistent.toml", "device": "sim", "security": {"mode": "tls"}}
    )
    expected = router_config(
        settings,
        listen=["tls/[::]:7447"],
        ca_file="/run/secrets/ca.pem",
        cert_file="/run/secrets/router.pem",
        key_file="/run/secrets/router.key",
    )
    assert shipped == expected
    zenoh.Config.from_json5(json.dumps(shipped))  # and Zenoh accepts it


def test_certs_command_writes_a_ca_and_one_certificate_per_name(tmp_path: Path) -> None:
    assert main(["certs", str(tmp_path), "--name", "gateway", "--name", "router=zenoh-router"]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {
        "ca.pem",
        "ca.key",
        "gateway.pem",
        "gateway.key",
        "router.pem",
        "router.key",
    }
    assert (tmp_path / "router.key").stat().st_mode & 0o077 == 0
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((tmp_path / "router.pem").read_bytes())
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "zenoh-router" in names.get_values_for_type(x509.DNSName)


def test_audit_logs_and_calls_every_sink_even_after_a_failing_one(
    caplog: pytest.LogCaptureFixture,
) -> None:
    got: list[dict[str, Any]] = []

    def broken(record: dict[str, Any]) -> None:
        raise RuntimeError("sink down")

    audit.add_sink(broken)
    audit.add_sink(got.append)
    try:
        with caplog.at_level("INFO", logger="stabplat.audit"):
            record = audit.audit("operator", "setpoint", "ok", channel="rest", status=200)
    finally:
        audit.remove_sink(broken)
        audit.remove_sink(got.append)
    assert got == [record]
    assert record["subject"] == "operator" and record["status"] == 200
    assert any("subject=operator command=setpoint result=ok" in r.message for r in caplog.records)


def test_refusals_are_counted_per_channel_and_logged_once_per_subject(
    caplog: pytest.LogCaptureFixture,
) -> None:
    refusals = Refusals()
    with caplog.at_level("WARNING", logger="gateway.security"):
        for _ in range(5):
            refusals.refuse("rest", "anonymous@10.0.0.9", "setpoint", "no valid bearer token")
        refusals.refuse("rest", "reader", "mode", "reader token")
    assert refusals.counters() == {"refused_rest": 6}
    lines = [r.message for r in caplog.records if r.name == "gateway.security"]
    assert len(lines) == 2
    assert "anonymous@10.0.0.9" in lines[0] and "reader" in lines[1]


def test_token_mode_over_tls_needs_a_password_but_no_client_certificate(
    tmp_path: Path, lab: Path
) -> None:
    from gateway_helpers import free_port

    endpoint = f"tls/localhost:{free_port()}"
    settings = make_settings(
        tmp_path,
        zenoh={"listen": [endpoint]},
        http={"token": "ops"},
        security={
            "mode": "token",
            "cert_file": str(lab / "gateway.pem"),
            "key_file": str(lab / "gateway.key"),
        },
    )
    assert check(settings) == []
    with pytest.raises(SecurityConfigError, match="tls/ listen endpoint needs"):
        check(make_settings(tmp_path, zenoh={"listen": [endpoint]}, http={"token": "ops"},
                            security={"mode": "token"}))  # fmt: skip

    def client(password: str | None) -> zenoh.Session:
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5(
            "transport/link/tls", json.dumps({"root_ca_certificate": str(lab / "ca.pem")})
        )
        if password is not None:
            config.insert_json5(
                "transport/auth/usrpwd", json.dumps({"user": "operator", "password": password})
            )
        return zenoh.open(config)

    with session_config(settings) as config:
        gateway = zenoh.open(config)
    try:
        with pytest.raises(zenoh.ZError):
            client(None)
        with client("ops") as operator:
            assert operator.info.routers_zid() == [gateway.info.zid()]
    finally:
        gateway.close()


def test_router_config_command_refuses_a_router_that_would_admit_everyone(
    capsys: pytest.CaptureFixture[str],
) -> None:
    none = ["--config", "/nonexistent.toml"]
    assert main(["zenoh-router-config", *none, "--security", "token"]) == 2
    assert "--users-file" in capsys.readouterr().err
    assert main(["zenoh-router-config", *none, "--security", "tls", "--ca", "ca.pem"]) == 2
    assert "--cert, --key" in capsys.readouterr().err
    argv = ["zenoh-router-config", *none, "--security", "token", "--users-file", "/run/u.txt"]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/run/u.txt"
    assert printed["access_control"]["default_permission"] == "deny"


def test_attack_table_names_tests_that_exist() -> None:
    """Every test docs/security.md cites as a proof exists in the file it names."""
    import re

    text = (ROOT / "docs" / "security.md").read_text(encoding="utf-8")
    table = text.split("## Attacks and defences", 1)[1].split("\n## ", 1)[0]
    cited = 0
    current = None  # a bare ::name is in the file named last
    for row in table.splitlines()[2:]:
        for ref in re.findall(r"`([^`]*::test_\w+|tests/\S+\.py|test_gateway_\w+\.py)`", row):
            path, _, name = ref.partition("::")
            if path:
                current = ROOT / "tests" / "gateway" / Path(path).name
            assert current is not None and current.is_file(), ref
            if name:
                assert f"def {name}(" in current.read_text(encoding="utf-8"), ref
                cited += 1
    assert cited >= 15
