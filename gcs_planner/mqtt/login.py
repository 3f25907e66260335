"""How to log in to the broker: the user's password and the TLS context, read and checked up
front so that a bad file is one line (MissionError, exit 2) before anything flies.

The password comes from a file private to its owner (mqtt.password_file, --mqtt-password-file)
or, without one, from the GCS_PLANNER_MQTT_PASSWORD environment variable: never from a URL,
a mission or the command line, where it would be readable in clear. No asyncio, no sockets.
"""

from __future__ import annotations

import os
import ssl
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ..errors import MissionError
from ..mission.model import MQTT_PASSWORD_ENV, BrokerAddress, MqttSettings

MAX_SECRET_FILE_BYTES = 4096
"""A password file is one short line: reading stops here (a device or a huge file is refused)."""


@dataclass(frozen=True)
class BrokerLogin:
    """The broker's address with what to present there."""

    address: BrokerAddress
    password: str | None = None
    tls: ssl.SSLContext | None = None


def broker_login(address: BrokerAddress, *, password_file: Path | None = None,
                 ca_file: Path | None = None, cert_file: Path | None = None,
                 key_file: Path | None = None,
                 environ: Mapping[str, str] | None = None) -> BrokerLogin:
    """Read the password (file, else environment) and build the TLS context; MissionError
    (one line) for a missing, unreadable, shared or malformed file."""
    environ = os.environ if environ is None else environ
    password = None
    if password_file is not None:
        if address.username is None:
            raise MissionError(f"MQTT password file {password_file}: the broker URL names no "
                               "user (mqtt://USER@host)")
        password = _read_password(password_file)
    elif address.username is not None and environ.get(MQTT_PASSWORD_ENV):
        password = environ[MQTT_PASSWORD_ENV]
    if not address.tls:
        if ca_file or cert_file or key_file:
            raise MissionError("MQTT CA, certificate and key files need an mqtts:// broker URL")
        return BrokerLogin(address, password)
    return BrokerLogin(address, password, _tls_context(ca_file, cert_file, key_file))


def settings_login(settings: MqttSettings) -> BrokerLogin:
    """broker_login for a mission's mqtt section."""
    return broker_login(settings.address, **settings.file_fields())


def _regular_file(path: Path, what: str) -> os.stat_result:
    try:
        info = path.stat()
    except OSError as exc:
        raise MissionError(f"{what} {path}: cannot read it ({exc.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise MissionError(f"{what} {path}: not a regular file")
    return info


def _private(path: Path, info: os.stat_result, what: str) -> None:
    if info.st_mode & 0o077:
        raise MissionError(f"{what} {path}: readable by others (mode "
                           f"{stat.S_IMODE(info.st_mode):04o}); make it private: chmod 600 {path}")


def _read_password(path: Path) -> str:
    what = "MQTT password file"
    _private(path, _regular_file(path, what), what)
    try:
        with path.open("rb") as file:
            data = file.read(MAX_SECRET_FILE_BYTES + 1)
    except OSError as exc:
        raise MissionError(f"{what} {path}: cannot read it ({exc.strerror})") from None
    if len(data) > MAX_SECRET_FILE_BYTES:
        raise MissionError(f"{what} {path}: longer than {MAX_SECRET_FILE_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise MissionError(f"{what} {path}: not UTF-8 text") from None
    password = text.removesuffix("\n").removesuffix("\r")
    if not password or any(c in password for c in "\r\n\0"):
        raise MissionError(f"{what} {path}: expected the password on one line")
    return password


def _no_passphrase() -> bytes:
    # Without a callback OpenSSL would prompt on the terminal for an encrypted key.
    raise MissionError("encrypted")


def _tls_context(ca_file: Path | None, cert_file: Path | None,
                 key_file: Path | None) -> ssl.SSLContext:
    if ca_file is not None:
        _regular_file(ca_file, "MQTT CA file")
    try:
        context = ssl.create_default_context(cafile=ca_file)
    except (ssl.SSLError, OSError, ValueError) as exc:
        raise MissionError(f"MQTT CA file {ca_file}: no PEM certificate in it "
                           f"({_reason(exc)})") from None
    if cert_file is None:
        return context
    _regular_file(cert_file, "MQTT client certificate")
    if key_file is not None:
        _private(key_file, _regular_file(key_file, "MQTT client key"), "MQTT client key")
    try:
        context.load_cert_chain(cert_file, key_file, password=_no_passphrase)
    except MissionError:
        raise MissionError(f"MQTT client key {key_file or cert_file}: encrypted; give an "
                           "unencrypted key (private to its owner)") from None
    except (ssl.SSLError, OSError, ValueError) as exc:
        raise MissionError(f"MQTT client certificate {cert_file} / key {key_file or cert_file}: "
                           f"not a PEM certificate and its matching key ({_reason(exc)})") from None
    return context


def _reason(exc: BaseException) -> str:
    reason = getattr(exc, "reason", None) or getattr(exc, "strerror", None) or str(exc)
    return str(reason).splitlines()[0] if str(reason) else type(exc).__name__
