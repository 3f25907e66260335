"""A real Mosquitto on a free loopback port, for tests: start, kill -9, restart on the same port.

Optionally as a site would run it: a password file (hashed by mosquitto_passwd), an ACL, and a
TLS listener whose CA, server and client certificates are made here with the openssl tool.
"""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

MOSQUITTO = Path("/usr/sbin/mosquitto")
MOSQUITTO_PASSWD = Path("/usr/bin/mosquitto_passwd")
OPENSSL = shutil.which("openssl")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@dataclass(frozen=True)
class Certificates:
    """A test CA, a server certificate for 127.0.0.1 / localhost and a client certificate."""

    ca: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path


def make_certificates(folder: Path, *, client_cn: str = "agent") -> Certificates:
    """EC P-256 keys, valid for two days; keys are written private (0600) by openssl."""
    assert OPENSSL, "needs the openssl tool"
    folder.mkdir(parents=True, exist_ok=True)

    def run(*args: str) -> None:
        subprocess.run([OPENSSL, *args], check=True, capture_output=True, cwd=folder)

    key = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    run("req", "-x509", *key, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
        "-subj", "/CN=gcs-planner test CA")
    leaf = {
        "server": ("/CN=localhost", "serverAuth",
                   "subjectAltName=IP:127.0.0.1,DNS:localhost\n"),
        "client": (f"/CN={client_cn}", "clientAuth", ""),
    }
    for name, (subject, usage, extra) in leaf.items():
        (folder / f"{name}.ext").write_text(
            "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
            f"extendedKeyUsage={usage}\nsubjectKeyIdentifier=hash\n"
            f"authorityKeyIdentifier=keyid\n{extra}")
        run("req", *key, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", subject)
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{name}.crt", "-days", "2", "-extfile", f"{name}.ext")
    for pem in folder.glob("*.key"):
        pem.chmod(0o600)
    return Certificates(folder / "ca.crt", folder / "server.crt", folder / "server.key",
                        folder / "client.crt", folder / "client.key")


class Mosquitto:
    """Blocking control methods: call them through asyncio.to_thread from inside an event loop.

    users: {name: password} -> a password file, anonymous clients refused; acl: the text of an
    ACL file; certificates: a second listener on `tls_port` (mqtts) that requires a client
    certificate signed by the CA. Every message is logged (log_type all) to `log`.
    """

    def __init__(self, workdir: Path, port: int | None = None, *,
                 users: dict[str, str] | None = None, acl: str | None = None,
                 certificates: Certificates | None = None) -> None:
        self.port = port or free_port()
        self.url = f"mqtt://127.0.0.1:{self.port}"
        self.tls_port = free_port() if certificates else None
        self.tls_url = f"mqtts://127.0.0.1:{self.tls_port}" if certificates else None
        self.config = workdir / "mosquitto.conf"
        self.log = workdir / "mosquitto.log"
        # No persistence: a restarted broker has lost every retained message, so whatever
        # retained state a test finds after a restart was published again by the client.
        # user root: the broker runs as the test's user, who can read the files below.
        lines = ["user root", "persistence false", f"log_dest file {self.log}", "log_type all",
                 f"listener {self.port} 127.0.0.1"]
        if users is None:
            lines.append("allow_anonymous true")
        else:
            passwords = workdir / "mosquitto.passwd"
            passwords.write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
            subprocess.run([str(MOSQUITTO_PASSWD), "-U", str(passwords)], check=True,
                           capture_output=True)  # hashes the file in place
            passwords.chmod(0o600)
            lines += ["allow_anonymous false", f"password_file {passwords}"]
        if acl is not None:
            acl_file = workdir / "mosquitto.acl"
            acl_file.write_text(acl)
            acl_file.chmod(0o600)
            lines.append(f"acl_file {acl_file}")
        if certificates is not None:
            lines += [f"listener {self.tls_port} 127.0.0.1", f"cafile {certificates.ca}",
                      f"certfile {certificates.server_cert}",
                      f"keyfile {certificates.server_key}", "require_certificate true"]
        self.config.write_text("\n".join(lines) + "\n")
        self._process: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 5.0) -> None:
        """Start and return once the port accepts connections."""
        with self.log.open("ab") as log:
            self._process = subprocess.Popen(
                [str(MOSQUITTO), "-c", str(self.config)], stdout=log, stderr=subprocess.STDOUT
            )
        deadline = time.monotonic() + timeout_s
        for port in filter(None, (self.port, self.tls_port)):
            while True:
                if self._process.poll() is not None:
                    raise RuntimeError(f"mosquitto exited: {self.log.read_text()[-500:]}")
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"mosquitto not listening on {port}") from None
                    time.sleep(0.02)  # polling a port: there is no readiness event to wait on

    def log_lines(self) -> list[str]:
        return self.log.read_text(errors="replace").splitlines()

    def freeze(self, frozen: bool = True) -> None:
        """SIGSTOP / SIGCONT: the broker's sockets stay open but nothing answers (a silent peer)."""
        if self._process is not None:
            self._process.send_signal(signal.SIGSTOP if frozen else signal.SIGCONT)

    def kill(self) -> None:
        """SIGKILL: clients see their connection drop with no DISCONNECT."""
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
            self._process.wait(timeout=5)
        self._process = None
