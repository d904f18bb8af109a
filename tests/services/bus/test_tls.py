"""TLS and access control on loopback (docs/tls.md): a real router on mutual TLS with the ACL of
services/bus/acl.py and a real motion service; who may connect and who may publish what."""

from __future__ import annotations

import os
import stat
import threading
import time

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from schemas import codec
from schemas import messages as m
from services.bus import Bus, BusError
from services.bus.acl import IDENTITIES, access_control, identity_of
from services.bus.certs import make_dir
from services.bus.ports import free_port
from tests.conftest import PY, spawn, stop


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_dir(d, list(IDENTITIES))
    return str(d)


@pytest.fixture
def tls_cell(certs):
    """A TLS router and the fake motion service on it, cell "t"; yields (endpoint, certs)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"SGTM_TLS": certs, "SGTM_CELL": "t"}
    router = spawn([PY, "-m", "sgtm", "bus"], endpoint=endpoint, env=env)
    motion = spawn([PY, "-m", "tests.fake_service", "motion"], endpoint=endpoint, env=env)
    try:
        with Bus(endpoint, cell="t", name="orchestrator", tls=certs, connect_timeout=15) as bus:
            bus.wait_for(["motion"], timeout=20)
        yield endpoint, certs
    finally:
        out = stop(motion)
        assert motion.returncode == 0, out
        stop(router)


def test_certs_name_each_identity_and_keep_keys_private(certs):
    for ident in IDENTITIES:
        cert = x509.load_pem_x509_certificate(open(os.path.join(certs, f"{ident}.pem"), "rb").read())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == ident
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        assert stat.S_IMODE(os.stat(os.path.join(certs, f"{ident}.key")).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(os.path.join(certs, "ca.key")).st_mode) == 0o600


def test_acl_table_is_the_issues():
    assert set(IDENTITIES["orchestrator"]) >= {"motion/req", "sensing/req", "detection/req", "orchestrator/decision",
                                               "orchestrator/status"}
    assert IDENTITIES["motion"] == ("motion/rep", "motion/state", "motion/robot", "motion/truth", "motion/stopped",
                                    "motion/reset_pending")
    assert IDENTITIES["sensing"] == ("sensing/rep",)
    assert IDENTITIES["recorder"] == ()
    assert set(IDENTITIES["client"]) == {"orchestrator/req", "motion/stop", "motion/reset_confirm"}  # + a reset's answer
    assert not {"motion/req", "motion/stop", "orchestrator/req"} & set(IDENTITIES["replay"])
    assert "sensing/rep" in IDENTITIES["replay"] and "motion/state" in IDENTITIES["replay"]
    assert identity_of("stop") == identity_of("launcher") == "client"
    acl = access_control()
    assert acl["default_permission"] == "deny"
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["put"] and r["flows"] == ["ingress"]}
    assert puts["client-put"] == ["sgtm/*/orchestrator/req", "sgtm/*/motion/reset_confirm", "sgtm/*/motion/stop"]
    assert "recorder-put" not in puts


def _command(rid: str) -> bytes:
    return codec.encode(m.ResetWorld(id=rid, stamp_ns=codec.now_ns(), tier=1, seed=7))


def test_tls_cell_roundtrip_and_acl(tls_cell):
    endpoint, certs = tls_cell
    with Bus(endpoint, cell="t", name="orchestrator", tls=certs) as orch, \
            Bus(endpoint, cell="t", name="client", tls=certs) as client:
        # the orchestrator may command motion: a request/reply round trip over TLS
        first = orch.call("motion", m.ResetWorld(id="", tier=1, seed=7), timeout=10)
        assert first.status == "ok" and first.state_seq == 1
        # a client's put on motion/req is dropped by the router: motion never answers it ...
        seen = threading.Event()
        orch.subscribe(orch.key("motion", "rep"), lambda k, p: codec.peek(p).id == "intruder:1" and seen.set())
        time.sleep(0.3)  # the subscriptions reach the router before anything is sent
        client.put(client.key("motion", "req"), _command("intruder:1"))
        assert not seen.wait(1.5)
        # ... nor runs it: the next command is motion's second, not its third
        assert orch.call("motion", m.ResetWorld(id="", tier=1, seed=7), timeout=10).state_seq == 2
        # what the client may publish, it does: the orchestrator sees its request
        got = threading.Event()
        orch.subscribe(orch.key("orchestrator", "req"), lambda k, p: got.set())
        time.sleep(0.3)
        client.publish("orchestrator", "req", m.RunRollout(id="c:1", tier=1, seed=1))
        assert got.wait(5)


def test_no_certificate_no_session(tls_cell, tmp_path):
    endpoint, certs = tls_cell
    # plain TCP to a TLS router, or TLS without a certificate: no session
    for ep in (endpoint, endpoint.replace("tcp/", "tls/")):
        with pytest.raises(BusError):
            Bus(ep, cell="t", name="client", connect_timeout=1.0)
    # TLS, but a certificate of another CA: no session either
    make_dir(tmp_path, ["client"])
    with pytest.raises(BusError):
        Bus(endpoint, cell="t", name="client", tls=str(tmp_path), connect_timeout=1.0)
    # no certificate for this identity in the directory: a clear error before connecting
    os.remove(tmp_path / "client.key")
    with pytest.raises(BusError, match="sgtm certs"):
        Bus(endpoint, cell="t", name="client", tls=str(tmp_path), connect_timeout=1.0)


def test_sgtm_certs_reuses_its_ca_and_refuses_unknown_identities(tmp_path):
    import subprocess

    from tests.conftest import REPO

    def certs(*args):
        return subprocess.run([PY, "-m", "sgtm", "certs", "--out", str(tmp_path), *args], cwd=REPO,
                              capture_output=True, text=True, timeout=60)

    assert certs("--identity", "client", "--host", "robot-pc").returncode == 0
    ca = (tmp_path / "ca.pem").read_bytes()
    assert certs("--identity", "motion").returncode == 0 and (tmp_path / "ca.pem").read_bytes() == ca
    cert = x509.load_pem_x509_certificate((tmp_path / "client.pem").read_bytes())
    assert "robot-pc" in cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value.get_values_for_type(x509.DNSName)
    bad = certs("--identity", "nobody")
    assert bad.returncode == 2 and "unknown identity nobody" in bad.stderr


def test_up_and_run_hand_an_absolute_tls_directory_on(tmp_path, monkeypatch):
    from sgtm.launcher import cell_variables

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SGTM_TLS", raising=False)
    assert "SGTM_TLS" not in cell_variables(None, None, None, None)
    assert cell_variables(None, None, None, None, "certs")["SGTM_TLS"] == str(tmp_path / "certs")
