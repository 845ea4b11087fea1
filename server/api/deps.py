"""Dependencies shared by the routes: the runtime, the current user, role requirements."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer

from server.auth import Role, User
from server.runtime import Runtime

oauth2_scheme = OAuth2PasswordBearer(tokenUrl="/api/token", auto_error=False)


def get_runtime(request: Request) -> Runtime:
    return request.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]


def current_user(runtime: RuntimeDep, token: Annotated[str | None, Depends(oauth2_scheme)]) -> User:
    """The user of a valid bearer token; 401 otherwise."""
    user = runtime.tokens.resolve(token) if token else None
    if user is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="not authenticated: a valid bearer token is required",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return user


def require(role: Role):
    """A dependency that admits users of ``role`` or higher; 403 below it."""

    def check(user: Annotated[User, Depends(current_user)]) -> User:
        if user.role < role:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                detail=f"this needs the {role.label} role; {user.name} is {user.role.label}",
            )
        return user

    return check


Viewer = Annotated[User, Depends(require(Role.VIEWER))]
Operator = Annotated[User, Depends(require(Role.OPERATOR))]
Physicist = Annotated[User, Depends(require(Role.PHYSICIST))]
