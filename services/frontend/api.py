"""REST routes of the frontend: thin, read from app state."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from shared.cell import CellConfig, builtin_cells

router = APIRouter(prefix="/api")


@router.get("/health", summary="Which services are alive")
async def health(request: Request) -> dict[str, Any]:
    services = request.app.state.health.snapshot()
    return {"bus": request.app.state.bus.url, "data": services, "count": len(services)}


@router.get("/cell", summary="The cell configuration in use", response_model=CellConfig)
async def cell(request: Request) -> CellConfig:
    config: CellConfig = request.app.state.cell
    return config


@router.get("/cells", summary="Built-in cell configurations")
async def cells() -> dict[str, Any]:
    names = builtin_cells()
    return {"data": names, "count": len(names)}
