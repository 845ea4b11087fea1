"""``couchtrack users``: add and list the server's users (DESIGN.md, "Command line").

::

    couchtrack users add NAME --role viewer|operator|physicist [--password-stdin]
                         [--data-dir DIR]
    couchtrack users list [--data-dir DIR]

Without ``--password-stdin`` the password is asked twice on the terminal. It is never
printed.
"""

from __future__ import annotations

import argparse
import getpass
import sys
from contextlib import closing
from pathlib import Path

from server.auth import Role, UserStore, check_new_password
from server.data_dir import default_data_dir
from server.database import database_path
from server.options import BadOption


def add_users_parser(sub: argparse._SubParsersAction) -> None:
    """Add the ``users`` sub-command, with its own ``add`` and ``list``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned; the sub-command's name is ``users``.
    """
    p = sub.add_parser(
        "users",
        help="add or list the users of the server",
        description="Add or list the users who may log in to the server's API.",
    )
    actions = p.add_subparsers(dest="users_action", required=True, metavar="ACTION")
    add = actions.add_parser("add", help="add a user", description="Add a user.")
    add.add_argument("name", metavar="NAME", help="1-64 letters, digits, '.', '_' or '-'")
    add.add_argument(
        "--role", required=True, choices=[role.label for role in Role], help="what it may do"
    )
    add.add_argument(
        "--password-stdin",
        action="store_true",
        help="read the password from the first line of stdin instead of asking",
    )
    listing = actions.add_parser("list", help="list the users", description="List the users.")
    for action in (add, listing):
        action.add_argument(
            "--data-dir",
            type=Path,
            metavar="DIR",
            help=f"the server's data directory (default {default_data_dir()})",
        )


def run_users_command(args: argparse.Namespace) -> int:
    """Add a user, or print the users (one a line: name, role).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by the parser of :func:`add_users_parser`.

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    BadOption
        No password to read (stdin not a terminal without --password-stdin), or the two
        entries differ.
    UserError
        A bad name, a short password or an existing user.
    """
    db_path = database_path(args.data_dir or default_data_dir())
    if args.users_action == "add":
        password = _read_password(args.name, args.password_stdin)
        with closing(UserStore(db_path)) as store:
            user = store.add(args.name, Role.parse(args.role), password)
        print(f"added user {user.name} with role {user.role.label}")
        return 0
    with closing(UserStore(db_path)) as store:
        users = store.list()
    width = max((len(user.name) for user in users), default=0)
    print("".join(f"{user.name:<{width}}  {user.role.label}\n" for user in users), end="")
    return 0


def _read_password(name: str, from_stdin: bool) -> str:
    """The new password: stdin's first line, or asked twice on the terminal."""
    if from_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    if not sys.stdin.isatty():
        raise BadOption("stdin is not a terminal: pipe the password and use --password-stdin")
    password = getpass.getpass(f"Password for {name}: ")
    check_new_password(password)
    if getpass.getpass("Repeat the password: ") != password:
        raise BadOption("password: the two entries differ")
    return password
