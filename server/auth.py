"""Users, passwords, login lockout and bearer tokens (DESIGN.md, "REST and websocket API").

Passwords are stored as argon2id hashes (pwdlib, default parameters) in the ``users`` table.
Repeated failed logins lock a name out for a while; the counter and the lock live in the
table, so a restart does not clear them. Tokens are opaque random strings kept in memory.
"""

from __future__ import annotations

import hashlib
import math
import re
import secrets
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import IntEnum
from pathlib import Path

from pwdlib import PasswordHash
from pwdlib.hashers.argon2 import Argon2Hasher

from server.database import connect, insert_audit

MIN_PASSWORD_LENGTH = 10
"""Characters a new password needs at least."""
NAME_PATTERN = re.compile(r"[A-Za-z0-9._-]{1,64}")
"""A user name: 1 to 64 ASCII letters, digits, ``.``, ``_`` or ``-``."""
MAX_FAILURES = 5
"""Consecutive failed logins after which a name is locked."""
FIRST_LOCK_S = 60.0
"""Lock after MAX_FAILURES failures (s); it doubles with each further failure."""
MAX_LOCK_S = 900.0
"""Longest lock (s)."""
UNKNOWN_NAMES_KEPT = 4096
"""Unknown names whose failed logins are counted (in memory), so that lockout, like the
error message, does not tell a real name from an unknown one."""
TOKEN_LIFETIME_S = 8 * 3600.0
"""Default lifetime of a bearer token (s)."""

_PASSWORD_HASH = PasswordHash((Argon2Hasher(),))


class Role(IntEnum):
    """What a user may do; a higher role can do what a lower can."""

    VIEWER = 1
    OPERATOR = 2
    PHYSICIST = 3

    @property
    def label(self) -> str:
        """The role's name as written in the database, the CLI and the API."""
        return self.name.lower()

    @classmethod
    def parse(cls, text: str) -> Role:
        """The role named ``text`` (``viewer``, ``operator`` or ``physicist``).

        Raises
        ------
        ValueError
            For any other text, naming the allowed values.
        """
        for role in cls:
            if role.label == text:
                return role
        allowed = ", ".join(role.label for role in cls)
        raise ValueError(f"role: must be one of {allowed}, not {text!r}")


@dataclass(frozen=True)
class User:
    """A user as the API sees it: a name and a role."""

    name: str
    role: Role


class UserError(ValueError):
    """A user that cannot be added; the message names the field (``name``, ``password``)."""


class LoginFailed(Exception):
    """Wrong name or password; the message is the same for both."""

    def __init__(self, message: str = "incorrect user name or password") -> None:
        super().__init__(message)


class LockedOut(LoginFailed):
    """Too many failed logins for this name; refused without checking the password.

    A subclass of LoginFailed, so a caller that only catches LoginFailed still refuses.

    Parameters
    ----------
    retry_after_s : float > 0
        Time until the lock ends (s).
    """

    def __init__(self, retry_after_s: float) -> None:
        super().__init__(f"too many failed logins; try again in {math.ceil(retry_after_s)} s")
        self.retry_after_s = retry_after_s


def check_new_password(password: str) -> None:
    """Refuse a new password shorter than MIN_PASSWORD_LENGTH characters.

    Raises
    ------
    UserError
        Naming the rule.
    """
    if len(password) < MIN_PASSWORD_LENGTH:
        raise UserError(f"password: must be at least {MIN_PASSWORD_LENGTH} characters")


def lock_duration_s(failures: int) -> float:
    """How long (s) a name is locked after ``failures`` consecutive failed logins.

    0 below MAX_FAILURES, then FIRST_LOCK_S doubling per further failure, up to MAX_LOCK_S.
    """
    if failures < MAX_FAILURES:
        return 0.0
    doublings = min(failures - MAX_FAILURES, 32)
    return min(FIRST_LOCK_S * 2.0**doublings, MAX_LOCK_S)


class UserStore:
    """The users in the server's SQLite database, and their logins.

    Safe to share between threads: one connection, used under a lock.

    Parameters
    ----------
    db_path : Path
        The database file (``server.database.database_path(data_dir)``); created if missing.
    clock : callable returning float
        Wall-clock time (s since the epoch); lock expiry is stored in it. Default time.time.
    """

    def __init__(self, db_path: Path, clock: Callable[[], float] = time.time) -> None:
        self._conn = connect(db_path)
        self._lock = threading.Lock()
        self._clock = clock
        self._unknown: dict[str, tuple[int, float]] = {}
        self._dummy_hash = _PASSWORD_HASH.hash(secrets.token_urlsafe(16))

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._conn.close()

    def add(self, name: str, role: Role, password: str, by: str = "cli") -> User:
        """Create a user; the audit trail records who (``by``) added whom with which role.

        Raises
        ------
        UserError
            For a bad name, a short password or an existing user, naming the field.
        """
        if not NAME_PATTERN.fullmatch(name):
            raise UserError(f"name: must be 1-64 letters, digits, '.', '_' or '-', not {name!r}")
        check_new_password(password)
        password_hash = _PASSWORD_HASH.hash(password)
        created_at = datetime.fromtimestamp(self._clock(), UTC).isoformat(timespec="seconds")
        try:
            with self._transaction() as conn:
                conn.execute(
                    "INSERT INTO users (name, role, password_hash, created_at) VALUES (?, ?, ?, ?)",
                    (name, role.label, password_hash, created_at),
                )
                insert_audit(conn, by, "user.add", name, None, {"role": role.label})
        except sqlite3.IntegrityError:
            raise UserError(f"name: user {name!r} already exists") from None
        return User(name, role)

    def count(self) -> int:
        """The number of users."""
        with self._lock:
            return self._conn.execute("SELECT COUNT(*) FROM users").fetchone()[0]

    def list(self) -> list[User]:
        """All users, by name."""
        with self._lock:
            rows = self._conn.execute("SELECT name, role FROM users ORDER BY name").fetchall()
        return [User(row["name"], Role.parse(row["role"])) for row in rows]

    def authenticate(self, name: str, password: str) -> User:
        """The user if ``password`` is theirs.

        The attempt counts as a failure until the password is verified, so parallel guesses
        cannot exceed the limit. An unknown name costs the same hash verification as a
        known one and is locked out the same way.

        Raises
        ------
        LockedOut
            While the name is locked (the password is not checked).
        LoginFailed
            For an unknown name or a wrong password.
        """
        row = self._count_attempt(name)
        ok, new_hash = _PASSWORD_HASH.verify_and_update(
            password, row["password_hash"] if row else self._dummy_hash
        )
        if not (ok and row):
            raise LoginFailed()
        with self._transaction() as conn:
            conn.execute(
                "UPDATE users SET failed_logins = 0, locked_until = 0, "
                "password_hash = COALESCE(?, password_hash) WHERE name = ?",
                (new_hash, name),
            )
        return User(name, Role.parse(row["role"]))

    def _count_attempt(self, name: str) -> sqlite3.Row | None:
        """Refuse a locked name, else count one more failure; the user's row or None."""
        now = self._clock()
        with self._transaction() as conn:
            row = conn.execute(
                "SELECT role, password_hash, failed_logins, locked_until FROM users WHERE name = ?",
                (name,),
            ).fetchone()
            failures, locked_until = (
                (row["failed_logins"], row["locked_until"])
                if row
                else self._unknown.get(name, (0, 0.0))
            )
            if now < locked_until:
                raise LockedOut(locked_until - now)
            failures += 1
            lock_s = lock_duration_s(failures)
            locked_until = now + lock_s if lock_s else 0.0
            if row:
                conn.execute(
                    "UPDATE users SET failed_logins = ?, locked_until = ? WHERE name = ?",
                    (failures, locked_until, name),
                )
            elif NAME_PATTERN.fullmatch(name):
                self._remember_unknown(name, failures, locked_until)
        return row

    def _remember_unknown(self, name: str, failures: int, locked_until: float) -> None:
        """Keep an unknown name's failures, forgetting the oldest beyond UNKNOWN_NAMES_KEPT."""
        self._unknown.pop(name, None)
        self._unknown[name] = (failures, locked_until)
        if len(self._unknown) > UNKNOWN_NAMES_KEPT:
            del self._unknown[next(iter(self._unknown))]

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """The connection, under the lock, in a write transaction (rolled back on error)."""
        with self._lock, self._conn:
            self._conn.execute("BEGIN IMMEDIATE")
            yield self._conn


def create_first_admin(store: UserStore) -> str | None:
    """On an empty store, add ``admin`` (physicist) with a random password.

    Returns
    -------
    str or None
        The password, for the caller to show once; None if the store already had users.
    """
    if store.count():
        return None
    password = secrets.token_urlsafe(12)
    store.add("admin", Role.PHYSICIST, password, by="system")
    return password


class TokenStore:
    """Opaque bearer tokens, in memory only (a restart logs everyone out).

    Only the tokens' SHA-256 digests are kept. Safe to share between threads.

    Parameters
    ----------
    lifetime_s : float > 0
        How long a token is valid after it is issued (s). Default 8 h.
    clock : callable returning float
        Monotonic time (s). Default time.monotonic.
    """

    def __init__(
        self,
        lifetime_s: float = TOKEN_LIFETIME_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not lifetime_s > 0:
            raise ValueError(f"lifetime_s: must be > 0 s, not {lifetime_s}")
        self._lifetime_s = lifetime_s
        self._clock = clock
        self._lock = threading.Lock()
        self._tokens: dict[str, tuple[User, float]] = {}

    def issue(self, user: User) -> tuple[str, float]:
        """A new token for ``user`` and its lifetime (s); expired tokens are dropped."""
        token = secrets.token_urlsafe(32)
        now = self._clock()
        with self._lock:
            self._tokens = {k: v for k, v in self._tokens.items() if now < v[1]}
            self._tokens[_digest(token)] = (user, now + self._lifetime_s)
        return token, self._lifetime_s

    def resolve(self, token: str) -> User | None:
        """The token's user, or None for an unknown or expired token (which is dropped)."""
        key = _digest(token)
        with self._lock:
            entry = self._tokens.get(key)
            if entry is None:
                return None
            user, expires_at = entry
            if self._clock() < expires_at:
                return user
            del self._tokens[key]
            return None

    def revoke(self, token: str) -> None:
        """Invalidate one token (logging out); an unknown token is ignored."""
        with self._lock:
            self._tokens.pop(_digest(token), None)

    def revoke_user(self, name: str) -> None:
        """Invalidate every token of the user ``name``."""
        with self._lock:
            self._tokens = {k: v for k, v in self._tokens.items() if v[0].name != name}


def _digest(token: str) -> str:
    """The dictionary key of a token: its SHA-256, hex."""
    return hashlib.sha256(token.encode()).hexdigest()
