"""The shipped LAN config (runtime/remote/configs/lan.json5) on loopback, with certificates made here: mutual TLS and
its access control let the configured robot through to a real `dynam3d serve` and keep everyone else out.

Certificates come from `openssl` (a CA, the workstation, robot scout1, an intruder with a valid certificate but an
unknown name, and a robot signed by another CA); only the certificate paths of the shipped file are changed, and only
127.0.0.1 endpoints are used, with the file's own scouting off.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from runtime.remote.client import RemoteStepProvider
from runtime.remote.schema import RemoteError
from runtime.remote.settings import RemoteConfig
from runtime.remote.transport import CONFIGS_DIR, is_loopback_only, make_config, scouting_off
from tools.serve_process import ServeProcess, free_port

pytestmark = pytest.mark.slow  # a serve process and four TLS handshakes
EXT = ("subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
       "extendedKeyUsage=serverAuth,clientAuth\n")


def _openssl(*args: str) -> None:
    assert shutil.which("openssl"), "this test makes its certificates with the openssl command: install openssl"
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


def _ca(folder: Path, name: str) -> tuple[Path, Path]:
    key, cert = folder / f"{name}-key.pem", folder / f"{name}.pem"
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "2",
             "-subj", f"/CN={name}")
    return key, cert


def _cert(folder: Path, cn: str, ca: tuple[Path, Path], file_name: str | None = None) -> None:
    name = file_name or cn
    key, csr, ext = folder / f"{name}-key.pem", folder / f"{name}.csr", folder / f"{name}.ext"
    ext.write_text(EXT)
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={cn}")
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[1]), "-CAkey", str(ca[0]), "-CAcreateserial",
             "-out", str(folder / f"{name}.pem"), "-days", "2", "-extfile", str(ext))


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("tls")
    ca = _ca(folder, "ca")
    for cn in ("workstation", "scout1", "intruder"):
        _cert(folder, cn, ca)
    _cert(folder, "scout1", _ca(folder, "other-ca"), file_name="forged")  # the right name, the wrong CA
    return folder


def _lan_config(pki: Path, robot_cert: str = "scout1") -> Path:
    """The shipped lan.json5 with its certificate folder pointed at `pki` and the robot side's key pair chosen."""
    text = (CONFIGS_DIR / "lan.json5").read_text().replace("/etc/dynam3d/tls/", f"{pki}/")
    text = text.replace("scout1-key.pem", f"{robot_cert}-key.pem").replace('scout1.pem"', f'{robot_cert}.pem"')
    path = pki / f"lan-{robot_cert}.json5"
    path.write_text(text)
    return path


def _hello(pki: Path, endpoint: str, robot_cert: str) -> dict:
    config = make_config(connect=[endpoint], config_file=_lan_config(pki, robot_cert))
    assert scouting_off(config) and endpoint.startswith("tls/127.0.0.1:")
    provider = RemoteStepProvider(config, "scout1", RemoteConfig(robot_id="scout1", server_lost_s=3.0))
    try:
        return provider.hello()
    finally:
        provider.close()


def test_lan_config_lets_the_robot_in_and_keeps_the_others_out(pki: Path, tiny_build: Path, tmp_path: Path) -> None:
    server_config = _lan_config(pki)
    assert not is_loopback_only(make_config(listen=["tls/127.0.0.1:1"], config_file=server_config))  # it is a LAN
    with ServeProcess(tiny_build, free_port(), tmp_path / "mem", "scout1", "--zenoh-config", str(server_config),
                      scheme="tls") as server:
        welcome = _hello(pki, server.endpoint, "scout1")
        assert welcome["server_id"] == "workstation" and welcome["robot_id"] == "scout1"
        for outsider in ("intruder", "forged"):  # a valid certificate with an unknown name; the right name, wrong CA
            with pytest.raises(RemoteError, match="no dynam3d server 'workstation' answered robot scout1"):
                _hello(pki, server.endpoint, outsider)
        assert _hello(pki, server.endpoint, "scout1")["server_id"] == "workstation"  # still serving its robot
