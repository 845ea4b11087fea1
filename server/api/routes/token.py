"""``POST /api/token``: OAuth2 password flow → bearer token; ``POST /api/logout``;
``GET /api/me``."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Response, status
from fastapi.security import OAuth2PasswordRequestForm
from pydantic import BaseModel

from server.api.deps import RuntimeDep, Viewer, oauth2_scheme
from server.auth import LockedOut, LoginFailed

router = APIRouter()


class TokenResponse(BaseModel):
    access_token: str
    token_type: str = "bearer"
    expires_in: float
    role: str


class Me(BaseModel):
    name: str
    role: str


@router.post("/api/token", responses={401: {}, 429: {}})
def login(
    runtime: RuntimeDep, form: Annotated[OAuth2PasswordRequestForm, Depends()]
) -> TokenResponse:
    """Exchange a user name and password for a bearer token (runs the password hash in a
    worker thread). Repeated failures lock the name out for a while (429, Retry-After)."""
    try:
        user = runtime.users.authenticate(form.username, form.password)
    except LockedOut as exc:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            detail=f"too many failed logins: try again in {exc.retry_after_s:.0f} s",
            headers={"Retry-After": str(max(1, round(exc.retry_after_s)))},
        ) from None
    except LoginFailed:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="wrong user name or password",
            headers={"WWW-Authenticate": "Bearer"},
        ) from None
    token, expires_in = runtime.tokens.issue(user)
    return TokenResponse(access_token=token, expires_in=expires_in, role=user.role.label)


@router.post("/api/logout", status_code=204, responses={401: {}})
def logout(
    runtime: RuntimeDep, _: Viewer, token: Annotated[str, Depends(oauth2_scheme)]
) -> Response:
    """End this token's validity now (the page's logout); other tokens stay valid."""
    runtime.tokens.revoke(token)
    return Response(status_code=204)


@router.get("/api/me")
def me(user: Viewer) -> Me:
    return Me(name=user.name, role=user.role.label)
