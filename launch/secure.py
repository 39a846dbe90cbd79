"""The secure profile: TLS certificates for a run and the router's access-control rules.

``python -m launch SCENARIO --secure`` runs the world and every agent as Zenoh
**clients** of one router-mode session (``python -m launch router --secure``)
over ``tls/127.0.0.1:PORT`` with mutual TLS: every process presents its own
certificate, signed by a CA made for the run, and the router names it by the
certificate's common name:

    world        the world process
    agent-{i}    agent i
    launcher     the launcher's liveliness watcher
    viewer       the live viewer (``python -m launch view``, ``--view``)
    router       the router (server certificate, SAN 127.0.0.1 / localhost)

Certificates are made with the ``cryptography`` package (ECDSA P-256, valid 7
days) into ``RUN_DIR/secure/`` (``ca.pem`` and ``<name>.pem`` / ``<name>-key.pem``,
keys mode 0600; the CA's key is discarded), or taken from ``--certs DIR`` with the
same file names.

Access control on the router (default deny; ingress = what a client may send or
declare, egress = what the router forwards to it):

    world      may put {ns}/agent/*/obs, {ns}/world/state, {ns}/formation, declare the
               formation queryable and reply on it, subscribe to {ns}/agent/*/cmd and to the
               agents' liveliness, declare {ns}/alive/world; receives commands, formation
               queries and agents' tokens.
    agent-i    may put only {ns}/agent/i/cmd, subscribe only to {ns}/agent/i/obs and
               {ns}/formation, query the formation, declare only {ns}/alive/agent/i and watch
               {ns}/alive/world; receives only its own observations, the formation (put
               and replies) and the world's token.
    launcher   may watch {ns}/alive/** and receives those tokens only.
    viewer     may only subscribe: to {ns}/world/state, {ns}/viewer/** and {ns}/formation
               (and query it), and watch {ns}/alive/world; receives those only. It can put,
               reply or declare nothing, so it cannot reach the world or the agents.

Declarations (who subscribes, who answers) are forwarded within {ns}/** to
everyone so that routing works; data (put, reply, query) only as listed. A
denied message is dropped silently by the router (docs/zenoh.md §3).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path
from typing import Iterable

ALL_DECLARATIONS = ["declare_subscriber", "declare_queryable", "liveliness_token"]


def identities(robots: int, viewer: bool = False) -> list[str]:
    return ["router", "world", "launcher"] + (["viewer"] if viewer else []) + [f"agent-{i}" for i in range(robots)]


def make_pki(directory: Path, names: Iterable[str], hosts: Iterable[str] = ("127.0.0.1", "localhost")) -> Path:
    """A CA and one certificate per name (CN = name) in ``directory``; returns it."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    until = now + datetime.timedelta(days=7)

    def write_key(key, path: Path) -> None:
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
        os.chmod(path, 0o600)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "formation-runtime run CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    (directory / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    # The CA's key is not written: no identity can be added to a run after it starts.
    sans = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(until)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (directory / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_key(key, directory / f"{name}-key.pem")
    return directory


def tls_files(directory: Path, name: str) -> dict[str, str]:
    """The certificate files of identity ``name`` (``protocol.zconfig.tls_identity``)."""
    from protocol.zconfig import tls_identity

    return tls_identity(directory, name)


def _rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rid, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": keys}


def access_control(namespace: str, robots: int) -> dict:
    """The router's ``access_control`` section (see the module docstring)."""
    ns = namespace
    rules = [
        _rule("declarations-out", "egress", ALL_DECLARATIONS, [f"{ns}/**"]),
        _rule("world-in-put", "ingress", ["put"], [f"{ns}/agent/*/obs", f"{ns}/world/state", f"{ns}/formation",
                                                   f"{ns}/viewer/**"]),
        _rule("world-in-sub", "ingress", ["declare_subscriber"], [f"{ns}/agent/*/cmd"]),
        _rule("world-in-queryable", "ingress", ["declare_queryable", "reply"], [f"{ns}/formation"]),
        _rule("world-in-token", "ingress", ["liveliness_token"], [f"{ns}/alive/world"]),
        _rule("world-in-watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{ns}/alive/agent/*"]),
        _rule("world-out", "egress", ["put"], [f"{ns}/agent/*/cmd"]),
        _rule("world-out-query", "egress", ["query"], [f"{ns}/formation"]),
        _rule("launcher-in", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [f"{ns}/alive/**"]),
        _rule("agents-formation-in", "ingress", ["declare_subscriber", "query"], [f"{ns}/formation"]),
        _rule("agents-formation-out", "egress", ["put", "reply"], [f"{ns}/formation"]),
        _rule("agents-watch-world", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{ns}/alive/world"]),
        _rule("viewer-in-sub", "ingress", ["declare_subscriber"],
              [f"{ns}/world/state", f"{ns}/viewer/**", f"{ns}/formation"]),
        _rule("viewer-in-query", "ingress", ["query"], [f"{ns}/formation"]),
        _rule("viewer-in-watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{ns}/alive/world"]),
        _rule("viewer-out", "egress", ["put"], [f"{ns}/world/state", f"{ns}/viewer/**", f"{ns}/formation"]),
        _rule("viewer-out-reply", "egress", ["reply"], [f"{ns}/formation"]),
    ]
    subjects = [{"id": "world", "cert_common_names": ["world"]},
                {"id": "launcher", "cert_common_names": ["launcher"]},
                {"id": "viewer", "cert_common_names": ["viewer"]}]
    policies = [
        {"id": "world", "subjects": ["world"],
         "rules": ["declarations-out", "world-in-put", "world-in-sub", "world-in-queryable", "world-in-token",
                   "world-in-watch", "world-out", "world-out-query"]},
        {"id": "launcher", "subjects": ["launcher"], "rules": ["declarations-out", "launcher-in"]},
        {"id": "viewer", "subjects": ["viewer"],
         "rules": ["declarations-out", "viewer-in-sub", "viewer-in-query", "viewer-in-watch", "viewer-out",
                   "viewer-out-reply"]},
    ]
    for i in range(robots):
        rules += [
            _rule(f"agent-{i}-in-put", "ingress", ["put"], [f"{ns}/agent/{i}/cmd"]),
            _rule(f"agent-{i}-in-sub", "ingress", ["declare_subscriber"], [f"{ns}/agent/{i}/obs"]),
            _rule(f"agent-{i}-in-token", "ingress", ["liveliness_token"], [f"{ns}/alive/agent/{i}"]),
            _rule(f"agent-{i}-out", "egress", ["put"], [f"{ns}/agent/{i}/obs"]),
        ]
        subjects.append({"id": f"agent-{i}", "cert_common_names": [f"agent-{i}"]})
        policies.append({"id": f"agent-{i}", "subjects": [f"agent-{i}"],
                         "rules": ["declarations-out", "agents-formation-in", "agents-formation-out",
                                   "agents-watch-world", f"agent-{i}-in-put", f"agent-{i}-in-sub",
                                   f"agent-{i}-in-token", f"agent-{i}-out"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
