"""Classroom mode: who may move the lab's controls, and the limits that keep one room's lab up.

A teacher starts `mixerlab serve --host 0.0.0.0 --teacher-token auto|FILE`. The token is a secret of
at least MIN_TOKEN_CHARS URL-safe characters. The teacher's page connects its websocket to
/teacher/TOKEN (the URL printed once at start-up says so through viser's `?websocket=` parameter);
every other page is a student's, read-only. docs/RELIABILITY.md has the threat model.
"""
from __future__ import annotations

import hmac
import ipaddress
import re
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mixerlab.settings.errors import UsageError
from mixerlab.lab.controls import ControlError

MIN_TOKEN_CHARS = 16
TEACHER_PATH = "/teacher/"
_TOKEN_CHARS = re.compile(r"^[A-Za-z0-9_-]+$")


def is_loopback(host: str) -> bool:
    """True for an address or name of this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(spec: str) -> str:
    """The teacher token: `auto` makes a new one; else the first line of the file spec names."""
    if spec == "auto":
        return secrets.token_urlsafe(24)
    path = Path(spec)
    try:
        token = path.read_text(encoding="utf-8").strip().splitlines()[0].strip()
    except (OSError, UnicodeDecodeError, IndexError) as exc:
        why = "it is empty" if isinstance(exc, IndexError) else getattr(exc, "strerror", None) or exc
        raise UsageError(f"--teacher-token '{spec}': cannot read a token from it ({why}); give auto or a file "
                         f"whose first line is the token") from None
    if len(token) < MIN_TOKEN_CHARS or not _TOKEN_CHARS.match(token):
        raise UsageError(f"--teacher-token '{spec}': the token must be at least {MIN_TOKEN_CHARS} characters of "
                         f"A-Z, a-z, 0-9, - and _ (it has {len(token)}); or give auto")
    return token


def check_host(host: str, token: str | None) -> None:
    """Binding beyond this machine needs a teacher token (else any laptop in the room moves the controls)."""
    if token is None and not is_loopback(host):
        raise UsageError(f"--host {host}: serving beyond this machine needs --teacher-token auto (or FILE), so that "
                         f"only the teacher's page moves the controls; or serve on --host 127.0.0.1")


@dataclass
class Classroom:
    """The teacher's token (None: no classroom, every client controls) and the room's limits."""

    token: str | None = None
    max_clients: int = 40
    rebuilds_per_minute: int = 4

    def is_teacher_path(self, path: str | None) -> bool:
        """Whether a websocket's request path carries the teacher token (compared in constant time)."""
        if self.token is None:
            return True
        if not path or not path.startswith(TEACHER_PATH):
            return False
        return hmac.compare_digest(path[len(TEACHER_PATH):].rstrip("/").encode(), self.token.encode())

    def urls(self, host: str, port: int) -> tuple[str, str | None]:
        """(the students' URL, the teacher's URL or None), with the host a browser in the room uses."""
        shown = host
        if host in ("0.0.0.0", "::", ""):
            shown = socket.gethostname()
        if ":" in shown:
            shown = f"[{shown}]"
        students = f"http://{shown}:{port}/"
        if self.token is None:
            return students, None
        return students, f"{students}?websocket=ws://{shown}:{port}{TEACHER_PATH}{self.token}"


class RebuildBudget:
    """At most `per_minute` rebuilds in any 60 s (a rebuild settles a new bed: seconds to minutes of CPU)."""

    def __init__(self, per_minute: int):
        self.per_minute = int(per_minute)
        self._times: list[float] = []
        self._lock = threading.Lock()

    def take(self) -> None:
        """Count one rebuild, or raise ControlError saying how long to wait."""
        now = time.monotonic()
        with self._lock:
            self._times = [t for t in self._times if now - t < 60.0]
            if len(self._times) >= self.per_minute:
                wait = 60.0 - (now - self._times[0])
                raise ControlError(f"Rebuild: at most {self.per_minute} a minute; wait {wait:.0f} s")
            self._times.append(now)
