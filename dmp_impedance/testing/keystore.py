"""An SROS2-layout keystore made with ``openssl`` alone (no ``ros2 security``, not on PyPI).

The layout ``ros2 security create_keystore`` / ``create_enclave`` writes::

    KEYSTORE/public/{ca,identity_ca,permissions_ca}.cert.pem
    KEYSTORE/private/{ca,identity_ca,permissions_ca}.key.pem
    KEYSTORE/enclaves/governance.{xml,p7s}
    KEYSTORE/enclaves/<enclave>/{cert.pem,key.pem,identity_ca.cert.pem,permissions_ca.cert.pem,
                                governance.p7s,permissions.xml,permissions.p7s}

One self-signed CA (prime256v1, as SROS2) is the identity and the permissions CA; each enclave
gets a key, a certificate signed by it (subject ``CN=<enclave>``) and S/MIME-signed governance
and permissions documents (allow everything on every domain). Enough for rcl to find the enclave
and for rmw_fastrtps to hand the files to Fast DDS; for tests of what happens then, not a
keystore to deploy (use ``ros2 security`` for that).
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Sequence

GOVERNANCE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains><id_range><min>0</min><max>230</max></id_range></domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"""

PERMISSIONS = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{enclave}">
      <subject_name>CN={enclave}</subject_name>
      <validity><not_before>2020-01-01T00:00:00</not_before><not_after>2040-01-01T00:00:00</not_after></validity>
      <allow_rule>
        <domains><id_range><min>0</min><max>230</max></id_range></domains>
        <publish><topics><topic>*</topic></topics></publish>
        <subscribe><topics><topic>*</topic></topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""


def openssl() -> str | None:
    """The ``openssl`` executable, or ``None``."""
    return shutil.which("openssl")


def _run(*args: str, cwd: Path) -> None:
    exe = openssl()
    if exe is None:
        raise FileNotFoundError("openssl not found on PATH")
    subprocess.run([exe, *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _sign(doc: Path, out: Path, ca_cert: Path, ca_key: Path, cwd: Path) -> None:
    _run("smime", "-sign", "-text", "-in", str(doc), "-out", str(out), "-signer", str(ca_cert),
         "-inkey", str(ca_key), cwd=cwd)


def create_keystore(root: Path, enclaves: Sequence[str]) -> Path:
    """Write an SROS2-layout keystore with ``enclaves`` (e.g. ``/dmp_impedance/fake_baxter``) to
    ``root`` (created) and return it."""
    root = Path(root)
    public, private, encl = root / "public", root / "private", root / "enclaves"
    for d in (public, private, encl):
        d.mkdir(parents=True, exist_ok=True)
    ca_key, ca_cert = private / "ca.key.pem", public / "ca.cert.pem"
    _run("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(ca_key), cwd=root)
    _run("req", "-new", "-x509", "-sha256", "-days", "30", "-key", str(ca_key), "-out", str(ca_cert),
         "-subj", "/CN=dmp_impedance test CA", cwd=root)
    for which in ("identity_ca", "permissions_ca"):
        shutil.copy2(ca_cert, public / f"{which}.cert.pem")
        shutil.copy2(ca_key, private / f"{which}.key.pem")
    (encl / "governance.xml").write_text(GOVERNANCE)
    _sign(encl / "governance.xml", encl / "governance.p7s", ca_cert, ca_key, root)
    for name in enclaves:
        d = encl / name.strip("/")
        d.mkdir(parents=True, exist_ok=True)
        _run("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(d / "key.pem"), cwd=root)
        # a subject CN with slashes needs them escaped in openssl's -subj syntax
        _run("req", "-new", "-sha256", "-key", str(d / "key.pem"), "-out", str(d / "req.csr"),
             "-subj", "/CN=" + name.replace("/", "\\/"), cwd=root)
        _run("x509", "-req", "-sha256", "-days", "30", "-in", str(d / "req.csr"), "-CA", str(ca_cert),
             "-CAkey", str(ca_key), "-CAcreateserial", "-out", str(d / "cert.pem"), cwd=root)
        (d / "req.csr").unlink()
        shutil.copy2(ca_cert, d / "identity_ca.cert.pem")
        shutil.copy2(ca_cert, d / "permissions_ca.cert.pem")
        shutil.copy2(encl / "governance.p7s", d / "governance.p7s")
        (d / "permissions.xml").write_text(PERMISSIONS.format(enclave=name))
        _sign(d / "permissions.xml", d / "permissions.p7s", ca_cert, ca_key, root)
    return root
