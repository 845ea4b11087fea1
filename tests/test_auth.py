"""Users, password hashes, login lockout and tokens, on real SQLite files."""

import sqlite3
from concurrent.futures import ThreadPoolExecutor

import pytest

from server.auth import (
    FIRST_LOCK_S,
    MAX_FAILURES,
    MAX_LOCK_S,
    LockedOut,
    LoginFailed,
    Role,
    TokenStore,
    User,
    UserError,
    UserStore,
    create_first_admin,
    lock_duration_s,
)
from server.database import database_path

PASSWORD = "correct horse battery"


class Clock:
    """A clock that moves only when told to (s)."""

    def __init__(self, now: float = 1_700_000_000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture
def db_path(tmp_path):
    return database_path(tmp_path)


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def store(db_path, clock):
    store = UserStore(db_path, clock=clock)
    yield store
    store.close()


def _row(db_path, name):
    with sqlite3.connect(db_path) as conn:
        conn.row_factory = sqlite3.Row
        return conn.execute("SELECT * FROM users WHERE name = ?", (name,)).fetchone()


def _fail(store, name, times):
    for _ in range(times):
        with pytest.raises(LoginFailed) as info:
            store.authenticate(name, "wrong password!")
        assert type(info.value) is LoginFailed


def test_roles_are_ordered_and_parse_their_labels():
    assert Role.VIEWER < Role.OPERATOR < Role.PHYSICIST
    assert [int(role) for role in Role] == [1, 2, 3]
    for role in Role:
        assert Role.parse(role.label) is role
    assert [role.label for role in Role] == ["viewer", "operator", "physicist"]
    with pytest.raises(ValueError, match="viewer, operator, physicist"):
        Role.parse("admin")


def test_stored_hash_is_argon2id_never_the_password(store, db_path):
    assert store.add("alice", Role.OPERATOR, PASSWORD) == User("alice", Role.OPERATOR)
    row = _row(db_path, "alice")
    assert row["password_hash"].startswith("$argon2id$")
    assert PASSWORD not in row["password_hash"]
    assert row["role"] == "operator"
    assert (row["failed_logins"], row["locked_until"]) == (0, 0)
    assert PASSWORD.encode() not in db_path.read_bytes()


def test_add_refuses_bad_name_short_password_and_duplicates(store):
    for name in ("", "a" * 65, "bob smith", "bob/x", "ünïcode"):
        with pytest.raises(UserError, match="^name: "):
            store.add(name, Role.VIEWER, PASSWORD)
    store.add("a" * 64, Role.VIEWER, PASSWORD)
    store.add("x.y_z-9", Role.VIEWER, PASSWORD)
    with pytest.raises(UserError, match="^password: must be at least 10 characters"):
        store.add("bob", Role.VIEWER, "9 chars!!")
    store.add("bob", Role.VIEWER, "10 chars!!")
    with pytest.raises(UserError, match="^name: user 'bob' already exists"):
        store.add("bob", Role.PHYSICIST, PASSWORD)
    assert store.count() == 3


def test_list_and_count(store):
    assert (store.count(), store.list()) == (0, [])
    store.add("zoe", Role.PHYSICIST, PASSWORD)
    store.add("adam", Role.VIEWER, PASSWORD)
    assert store.count() == 2
    assert store.list() == [User("adam", Role.VIEWER), User("zoe", Role.PHYSICIST)]


def test_authenticate_right_wrong_and_unknown(store):
    store.add("alice", Role.OPERATOR, PASSWORD)
    assert store.authenticate("alice", PASSWORD) == User("alice", Role.OPERATOR)
    with pytest.raises(LoginFailed) as wrong:
        store.authenticate("alice", PASSWORD + "x")
    with pytest.raises(LoginFailed) as unknown:
        store.authenticate("mallory", PASSWORD)
    assert str(wrong.value) == str(unknown.value) == "incorrect user name or password"


def test_lockout_after_exactly_five_failures(store, db_path, clock):
    store.add("alice", Role.OPERATOR, PASSWORD)
    _fail(store, "alice", MAX_FAILURES - 1)
    assert _row(db_path, "alice")["failed_logins"] == 4
    _fail(store, "alice", 1)
    clock.advance(10.0)
    with pytest.raises(LockedOut) as info:
        store.authenticate("alice", PASSWORD)
    assert info.value.retry_after_s == pytest.approx(FIRST_LOCK_S - 10.0)
    assert "50 s" in str(info.value)
    clock.advance(50.1)
    assert store.authenticate("alice", PASSWORD) == User("alice", Role.OPERATOR)
    row = _row(db_path, "alice")
    assert (row["failed_logins"], row["locked_until"]) == (0, 0)


def test_success_resets_the_counter(store):
    store.add("alice", Role.OPERATOR, PASSWORD)
    _fail(store, "alice", MAX_FAILURES - 1)
    store.authenticate("alice", PASSWORD)
    _fail(store, "alice", MAX_FAILURES - 1)
    assert store.authenticate("alice", PASSWORD).name == "alice"


def test_lock_doubles_with_each_further_failure_up_to_15_min(store, clock):
    store.add("alice", Role.OPERATOR, PASSWORD)
    _fail(store, "alice", MAX_FAILURES)
    for expected_s in (60.0, 120.0, 240.0, 480.0, 900.0, 900.0):
        with pytest.raises(LockedOut) as info:
            store.authenticate("alice", PASSWORD)
        assert info.value.retry_after_s == pytest.approx(expected_s)
        clock.advance(expected_s)
        _fail(store, "alice", 1)
    assert [lock_duration_s(n) for n in range(1, 11)] == [0, 0, 0, 0, 60, 120, 240, 480, 900, 900]
    assert lock_duration_s(10**6) == MAX_LOCK_S


def test_attempts_while_locked_do_not_extend_the_lock(store, clock):
    store.add("alice", Role.OPERATOR, PASSWORD)
    _fail(store, "alice", MAX_FAILURES)
    for _ in range(3):
        with pytest.raises(LockedOut):
            store.authenticate("alice", "wrong password!")
    clock.advance(FIRST_LOCK_S)
    assert store.authenticate("alice", PASSWORD).role is Role.OPERATOR


def test_lock_persists_across_stores(db_path, clock):
    first = UserStore(db_path, clock=clock)
    first.add("alice", Role.OPERATOR, PASSWORD)
    _fail(first, "alice", MAX_FAILURES)
    first.close()
    clock.advance(20.0)
    second = UserStore(db_path, clock=clock)
    with pytest.raises(LockedOut) as info:
        second.authenticate("alice", PASSWORD)
    assert info.value.retry_after_s == pytest.approx(40.0)
    second.close()


def test_unknown_names_lock_out_like_real_ones(store, clock):
    _fail(store, "mallory", MAX_FAILURES)
    with pytest.raises(LockedOut) as info:
        store.authenticate("mallory", PASSWORD)
    assert info.value.retry_after_s == pytest.approx(FIRST_LOCK_S)


def test_first_admin_is_created_once_and_can_log_in(store):
    password = create_first_admin(store)
    assert password is not None and len(password) >= 10
    assert store.authenticate("admin", password) == User("admin", Role.PHYSICIST)
    assert create_first_admin(store) is None
    assert store.count() == 1


def test_first_admin_not_created_when_users_exist(store):
    store.add("alice", Role.VIEWER, PASSWORD)
    assert create_first_admin(store) is None
    assert store.list() == [User("alice", Role.VIEWER)]


def test_tokens_resolve_expire_and_revoke(clock):
    tokens = TokenStore(lifetime_s=100.0, clock=clock)
    alice, bob = User("alice", Role.OPERATOR), User("bob", Role.VIEWER)
    token, expires_in_s = tokens.issue(alice)
    assert expires_in_s == 100.0 and len(token) >= 43
    assert tokens.resolve(token) == alice
    assert tokens.resolve("not a token") is None
    clock.advance(99.9)
    assert tokens.resolve(token) == alice
    clock.advance(0.1)
    assert tokens.resolve(token) is None
    first, _ = tokens.issue(alice)
    second, _ = tokens.issue(alice)
    other, _ = tokens.issue(bob)
    assert len({first, second, other}) == 3
    tokens.revoke(first)
    tokens.revoke("not a token")  # ignored
    assert (tokens.resolve(first), tokens.resolve(second)) == (None, alice)
    tokens.revoke_user("alice")
    assert (tokens.resolve(first), tokens.resolve(second), tokens.resolve(other)) == (
        None,
        None,
        bob,
    )


def test_token_defaults_and_bad_lifetime():
    token, expires_in_s = TokenStore().issue(User("alice", Role.VIEWER))
    assert expires_in_s == 8 * 3600.0
    with pytest.raises(ValueError, match="lifetime_s"):
        TokenStore(lifetime_s=0.0)


def test_parallel_guesses_cannot_exceed_the_limit(store):
    store.add("alice", Role.OPERATOR, PASSWORD)

    def guess(_):
        try:
            store.authenticate("alice", "wrong password!")
        except LoginFailed as exc:
            return type(exc)

    with ThreadPoolExecutor(max_workers=8) as pool:
        outcomes = list(pool.map(guess, range(8)))
    assert (outcomes.count(LoginFailed), outcomes.count(LockedOut)) == (MAX_FAILURES, 3)


def test_adding_a_user_is_audited(store, db_path):
    store.add("carol", Role.OPERATOR, "a-long-password", by="admin")
    with sqlite3.connect(db_path) as conn:
        rows = conn.execute("SELECT user, action, target, old, new FROM audit").fetchall()
    assert rows == [("admin", "user.add", "carol", "null", '{"role": "operator"}')]
