"""``couchtrack users``: add and list users in a data directory, exit codes and messages."""

import getpass
import io
import sys

import pytest

from server.auth import Role, User, UserStore
from server.cli import main
from server.data_dir import default_data_dir
from server.database import database_path

PASSWORD = "correct horse battery"


class Terminal(io.StringIO):
    """stdin that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def _add(tmp_path, monkeypatch, name, role, stdin=PASSWORD + "\n"):
    monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
    return main(
        ["users", "add", name, "--role", role, "--password-stdin", "--data-dir", str(tmp_path)]
    )


def _users(tmp_path):
    store = UserStore(database_path(tmp_path))
    try:
        return store.list()
    finally:
        store.close()


def test_add_with_password_stdin(tmp_path, monkeypatch, capsys):
    assert _add(tmp_path, monkeypatch, "alice", "operator") == 0
    out, err = capsys.readouterr()
    assert out == "added user alice with role operator\n" and err == ""
    assert PASSWORD not in out
    assert _users(tmp_path) == [User("alice", Role.OPERATOR)]
    store = UserStore(database_path(tmp_path))
    assert store.authenticate("alice", PASSWORD) == User("alice", Role.OPERATOR)
    store.close()


def test_bad_role_exits_2(tmp_path, monkeypatch, capsys):
    with pytest.raises(SystemExit) as info:
        _add(tmp_path, monkeypatch, "alice", "admin")
    assert info.value.code == 2
    assert "--role" in capsys.readouterr().err


def test_short_password_exits_2_naming_the_rule(tmp_path, monkeypatch, capsys):
    assert _add(tmp_path, monkeypatch, "alice", "viewer", stdin="short\n") == 2
    err = capsys.readouterr().err
    assert "couchtrack users: error: password: must be at least 10 characters" in err
    assert _users(tmp_path) == []


def test_bad_name_exits_2(tmp_path, monkeypatch, capsys):
    assert _add(tmp_path, monkeypatch, "bob smith", "viewer") == 2
    assert "error: name: " in capsys.readouterr().err


def test_duplicate_user_exits_2(tmp_path, monkeypatch, capsys):
    assert _add(tmp_path, monkeypatch, "alice", "viewer") == 0
    assert _add(tmp_path, monkeypatch, "alice", "physicist") == 2
    assert "name: user 'alice' already exists" in capsys.readouterr().err
    assert _users(tmp_path) == [User("alice", Role.VIEWER)]


def test_without_password_stdin_and_no_terminal_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdin", io.StringIO(PASSWORD + "\n"))
    assert main(["users", "add", "alice", "--role", "viewer", "--data-dir", str(tmp_path)]) == 2
    assert "use --password-stdin" in capsys.readouterr().err
    assert _users(tmp_path) == []


@pytest.mark.parametrize(
    ("entries", "status"),
    [((PASSWORD, PASSWORD), 0), ((PASSWORD, PASSWORD + "x"), 2), (("short", "short"), 2)],
)
def test_terminal_prompts_twice(tmp_path, monkeypatch, capsys, entries, status):
    answers = iter(entries)
    monkeypatch.setattr(sys, "stdin", Terminal())
    monkeypatch.setattr(getpass, "getpass", lambda prompt: next(answers))
    args = ["users", "add", "alice", "--role", "physicist", "--data-dir", str(tmp_path)]
    assert main(args) == status
    expected = [User("alice", Role.PHYSICIST)] if status == 0 else []
    assert _users(tmp_path) == expected
    assert PASSWORD not in capsys.readouterr().out


def test_list(tmp_path, monkeypatch, capsys):
    assert main(["users", "list", "--data-dir", str(tmp_path)]) == 0
    assert capsys.readouterr().out == ""
    _add(tmp_path, monkeypatch, "zoe", "physicist")
    _add(tmp_path, monkeypatch, "al", "viewer")
    capsys.readouterr()
    assert main(["users", "list", "--data-dir", str(tmp_path)]) == 0
    assert capsys.readouterr().out == "al   viewer\nzoe  physicist\n"


def test_default_data_dir_is_per_user():
    path = default_data_dir()
    assert path.is_absolute() and path.name == "couchtrack"
