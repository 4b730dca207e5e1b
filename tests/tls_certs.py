"""Test certificates made at test time with the ``openssl`` CLI (no key is ever committed).

One CA signs the router's server certificate (``localhost``, 127.0.0.1) and a client
certificate per role; the role is the certificate's common name, which the router's access
control matches (deploy/zenoh/router-acl-tls.json5). ``rogue`` is signed by another CA.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

ROLES = ("intentd-daemon", "intentd-robot", "intentd-source", "intentd-operator")


def have_openssl() -> bool:
    return shutil.which("openssl") is not None


def _run(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _ca(d: Path, name: str) -> None:
    _run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", f"{name}-key.pem", "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}",
         "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
         cwd=d)


def _leaf(d: Path, name: str, ca: str, ext: str) -> None:
    _run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", f"{name}-key.pem", "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=d)
    (d / f"{name}.ext").write_text(ext)
    _run("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}-key.pem",
         "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)


def make_certs(d: Path) -> Path:
    """Write ca.pem, router(-key).pem, <role>(-key).pem and rogue(-key).pem into ``d``."""
    d.mkdir(parents=True, exist_ok=True)
    _ca(d, "ca")
    _leaf(d, "router", "ca", "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n"
          "keyUsage=critical,digitalSignature\n")
    for role in ROLES:
        _leaf(d, role, "ca", "extendedKeyUsage=clientAuth\nkeyUsage=critical,digitalSignature\n")
    _ca(d, "other-ca")
    _leaf(d, "rogue", "other-ca", "extendedKeyUsage=clientAuth\nkeyUsage=critical,digitalSignature\n")
    return d
