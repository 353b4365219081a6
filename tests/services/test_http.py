"""The shared error handlers: bad input is a 4xx naming the field, never a 500, even when it holds NaN or inf."""

from __future__ import annotations

import httpx
from fastapi import FastAPI
from pydantic import BaseModel

from services.http import install_error_handlers
from shared.errors import InvalidInput


class Body(BaseModel):
    position: list[float]
    mode: int


def _app() -> FastAPI:
    app = FastAPI()
    install_error_handlers(app)

    @app.post("/echo")
    async def echo(body: Body) -> dict[str, object]:
        return {"ok": True}

    @app.post("/refuse")
    async def refuse(body: Body) -> dict[str, object]:
        raise InvalidInput("position is not finite", field="position", value=body.position[0])

    return app


async def test_non_finite_input_is_echoed_in_a_422_not_a_500() -> None:
    transport = httpx.ASGITransport(app=_app())
    async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
        # Python's json writes -Infinity / NaN; a client library may send them.
        json = {"content-type": "application/json"}
        r = await client.post("/echo", content=b'{"position": [1.0, -Infinity], "mode": NaN}', headers=json)
        assert r.status_code == 422
        assert any(e["loc"] == ["body", "mode"] for e in r.json()["detail"])
        r = await client.post("/refuse", content=b'{"position": [Infinity], "mode": 1}', headers=json)
        assert r.status_code == 422
        body = r.json()
        assert body["field"] == "position" and body["details"]["value"] == "inf"
