"""Who may use the pendant, and for what: sign-in, sessions and roles.

Like a local Jupyter server, the pendant makes a random token at each start and prints the URL
that carries it; opening that URL (or typing the token into the sign-in form) exchanges it for a
session cookie. A password file (:func:`load_users`, written by ``leadthrough pendant-user``)
adds named accounts, each with a role. Without a session the server gives nothing but the
sign-in form: no state, no configuration, no websocket.

Roles, each one able to do what the one before it can:

* ``viewer``: watch, and press STOP;
* ``operator``: teach, replay at up to 1x, guide the simulated hand with the mouse;
* ``engineer``: switch the supervisors (simulation only), replay faster than 1x.

STOP is never refused to a signed-in page: it only makes the robot safer.

Secrets are compared in constant time (:func:`hmac.compare_digest`); passwords are stored as
scrypt hashes (:func:`hashlib.scrypt`, the standard library's memory-hard KDF); password
failures are rate-limited per client address and in total (:class:`FailureLimit`); the token, 256
random bits, is not (nobody can lock the console's URL out by failing on purpose). A session
stays alive while a page of it is connected and ends after :data:`SESSION_IDLE` without one, or
:data:`SESSION_MAX` after sign-in; its pages' websockets are closed then. Sessions live in this
process only: a restart signs every page out.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import math
import os
import secrets
import stat
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

from leadthrough.pendant.controls import HandReq, ReleaseReq, ReplayReq, Request, StopReq, SupervisorReq, TeachReq

Role = Literal["viewer", "operator", "engineer"]
ROLES: tuple[Role, ...] = get_args(Role)
_RANK: dict[Role, int] = {r: i for i, r in enumerate(ROLES)}

COOKIE = "leadthrough_pendant"
SESSION_IDLE = 8 * 3600.0  # s without a request after which a session ends
SESSION_MAX = 7 * 24 * 3600.0  # s after sign-in after which a session ends in any case
MAX_SESSIONS = 64  # the oldest goes when another signs in
#: password failures allowed per client address within :data:`FAIL_WINDOW` [s], and in total
FAIL_PER_CLIENT = 5
FAIL_TOTAL = 30
FAIL_WINDOW = 60.0
#: scrypt cost (RFC 7914): N = 2^14, r = 8, p = 1, 16 MiB of memory, ~50 ms a hash here
SCRYPT_N, SCRYPT_R, SCRYPT_P = 1 << 14, 8, 1
_NAME_OK = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")


def at_least(role: Role, needed: Role) -> bool:
    """Whether ``role`` may do what ``needed`` may."""
    return _RANK[role] >= _RANK[needed]


def refusal(role: Role, req: Request) -> str | None:
    """Why ``role`` may not make request ``req``, or None if it may."""
    if isinstance(req, StopReq):
        return None
    if isinstance(req, (HandReq, TeachReq, ReleaseReq)):
        needed: Role = "operator"
    elif isinstance(req, ReplayReq):
        needed = "engineer" if req.speed > 1.0 else "operator"
    elif isinstance(req, SupervisorReq):
        needed = "engineer"
    else:  # pragma: no cover - the request union is closed
        return "unknown request"
    if at_least(role, needed):
        return None
    what = f"replay at {req.speed:g}x" if isinstance(req, ReplayReq) else req.type
    return f"{what} needs the {needed} role (this page is {role})"


# ------------------------------------------------------------------------------------- passwords
def hash_password(password: str) -> str:
    """An scrypt hash of ``password``: ``scrypt$N$r$p$salt$hash`` (base64)."""
    if not password:
        raise ValueError("empty password")
    salt = os.urandom(16)
    dk = hashlib.scrypt(password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=32)
    b64 = base64.b64encode
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${b64(salt).decode()}${b64(dk).decode()}"


def check_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches ``stored`` (:func:`hash_password`), in constant time."""
    try:
        kind, n, r, p, salt, want = stored.split("$")
        n_, r_, p_ = int(n), int(r), int(p)
        if kind != "scrypt" or not (1 << 10 <= n_ <= 1 << 20 and 1 <= r_ <= 32 and 1 <= p_ <= 4):
            return False
        got = hashlib.scrypt(
            password.encode(), salt=base64.b64decode(salt), n=n_, r=r_, p=p_, dklen=32, maxmem=256 << 20
        )
        return hmac.compare_digest(got, base64.b64decode(want))
    except (ValueError, TypeError):
        return False


@dataclass(frozen=True)
class User:
    """One account of the password file."""

    name: str
    role: Role
    hashed: str


def valid_name(name: str) -> bool:
    """A user name: 1-64 letters, digits, ``_``, ``-``, ``.``."""
    return 0 < len(name) <= 64 and all(c in _NAME_OK for c in name)


def load_users(path: Path) -> dict[str, User]:
    """The accounts of password file ``path``: lines ``name:role:hash``; ``#`` comments.

    Raises ValueError (one line, naming the file and line) for a malformed file, and for one
    that others than its owner may read or write (like ssh's key files)."""
    st = path.stat()
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"{path}: readable or writable by others (mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    users: dict[str, User] = {}
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(":")
        if len(parts) != 3 or not valid_name(parts[0]) or parts[1] not in ROLES or not parts[2].startswith("scrypt$"):
            raise ValueError(f"{path}:{i}: expected name:role:scrypt-hash with a role of {', '.join(ROLES)}")
        if parts[0] in users:
            raise ValueError(f"{path}:{i}: user {parts[0]!r} twice")
        role: Role = parts[1]  # checked against ROLES above
        users[parts[0]] = User(parts[0], role, parts[2])
    return users


def write_user(path: Path, name: str, role: Role, password: str) -> None:
    """Add or replace account ``name`` in password file ``path`` (made 0600 if new)."""
    if not valid_name(name):
        raise ValueError(f"user name {name!r}: 1-64 letters, digits, '_', '-', '.'")
    if role not in ROLES:
        raise ValueError(f"role {role!r}: one of {', '.join(ROLES)}")
    lines: list[str] = []
    if path.exists():
        load_users(path)  # refuse to extend a malformed or open file
        lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.split(":", 1)[0] != name]
    lines.append(f"{name}:{role}:{hash_password(password)}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------- sessions
@dataclass
class Session:
    """A signed-in page: who, with which role, since when [s, monotonic]."""

    user: str
    role: Role
    created: float
    seen: float


@dataclass
class FailureLimit:
    """Sign-in failures: at most :data:`FAIL_PER_CLIENT` per client address and
    :data:`FAIL_TOTAL` in all within :data:`FAIL_WINDOW`; past that every attempt is refused
    unchecked until the window has moved on."""

    per_client: int = FAIL_PER_CLIENT
    total: int = FAIL_TOTAL
    window: float = FAIL_WINDOW
    _by_client: dict[str, deque[float]] = field(default_factory=dict)
    _all: deque[float] = field(default_factory=deque)

    def _trim(self, q: deque[float], now: float) -> None:
        while q and now - q[0] > self.window:
            q.popleft()

    def blocked(self, client: str, now: float) -> bool:
        """Whether ``client``'s next attempt is refused unchecked."""
        self._trim(self._all, now)
        q = self._by_client.get(client)
        if q is not None:
            self._trim(q, now)
            if not q:
                del self._by_client[client]
                q = None
        return len(self._all) >= self.total or (q is not None and len(q) >= self.per_client)

    def failed(self, client: str, now: float) -> None:
        """Count one failure of ``client``."""
        if len(self._by_client) > 4096:  # a flood of addresses: forget the quiet ones
            for c in [c for c, q in self._by_client.items() if not q or now - q[-1] > self.window]:
                del self._by_client[c]
        self._by_client.setdefault(client, deque()).append(now)
        self._all.append(now)


class Auth:
    """The pendant's credentials and signed-in sessions (one per server; used from its thread).

    ``token``: the start's random token (None: no token sign-in); ``token_role``: the role it
    gives; ``users``: the password file's accounts."""

    def __init__(self, token: str | None, token_role: Role, users: dict[str, User] | None = None) -> None:
        if token_role not in ROLES:
            raise ValueError(f"token role {token_role!r}: one of {', '.join(ROLES)}")
        if token is None and not users:
            raise ValueError("no way to sign in: neither a token nor a password file with an account")
        self.token = token
        self.token_role: Role = token_role
        self.users = users or {}
        self.sessions: dict[str, Session] = {}
        self.limit = FailureLimit()
        self.failures = 0  # sign-in attempts refused (wrong, or over the limit)
        self.refused = 0  # requests refused for want of a session or a role
        # a fixed hash to check when the user is unknown, so both cases take the same time
        self._dummy = hash_password(secrets.token_hex(8))

    @staticmethod
    def new_token() -> str:
        """A random sign-in token (256 bits, URL-safe)."""
        return secrets.token_urlsafe(32)

    def sign_in(self, client: str, *, token: str = "", user: str = "", password: str = "") -> tuple[str | None, str]:
        """(session id, "") for good credentials, else (None, why). ``client``: the address."""
        now = time.monotonic()
        who: tuple[str, Role] | None = None
        if token:  # 256 random bits: no guessing to slow down, and no lock-out for others to provoke
            if self.token is not None and hmac.compare_digest(token.encode(), self.token.encode()):
                who = ("token", self.token_role)
            else:
                self.failures += 1
                return None, "wrong token"
        elif self.limit.blocked(client, now):
            self.failures += 1
            return None, "too many failed sign-ins: wait a minute"
        elif user or password:
            u = self.users.get(user)
            ok = check_password(password, u.hashed if u is not None else self._dummy)
            if u is not None and ok:
                who = (u.name, u.role)
        if who is None:
            self.limit.failed(client, now)
            self.failures += 1
            return None, "wrong user or password"
        while len(self.sessions) >= MAX_SESSIONS:
            del self.sessions[min(self.sessions, key=lambda s: self.sessions[s].seen)]
        sid = secrets.token_urlsafe(32)
        self.sessions[sid] = Session(who[0], who[1], now, now)
        return sid, ""

    def session(self, sid: str | None) -> Session | None:
        """The live session of cookie value ``sid``, or None (absent, unknown or expired)."""
        if not sid or len(sid) > 128:
            return None
        now = time.monotonic()
        # look the id up by constant-time comparison, not by the dict's hash (no timing oracle)
        found = next((k for k in self.sessions if hmac.compare_digest(k.encode(), sid.encode())), None)
        if found is None:
            return None
        s = self.sessions[found]
        if now - s.seen > SESSION_IDLE or now - s.created > SESSION_MAX or not math.isfinite(now):
            del self.sessions[found]
            return None
        s.seen = now
        return s

    def sign_out(self, sid: str | None) -> None:
        """End the session of cookie value ``sid`` (if any)."""
        if sid:
            for k in [k for k in self.sessions if hmac.compare_digest(k.encode(), sid.encode())]:
                del self.sessions[k]
