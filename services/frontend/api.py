"""REST routes of the frontend: thin, read from app state."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from services.frontend.geometry import cell_geometry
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


@router.get("/cell/geometry", summary="The cell's kinematics, link boxes, ports, masters and tissue, for the 3-D view")
async def geometry(request: Request) -> dict[str, Any]:
    # A few milliseconds per call; the page asks once per visit, so nothing is cached.
    return cell_geometry(request.app.state.cell)


@router.get("/cells", summary="Built-in cell configurations")
async def cells() -> dict[str, Any]:
    names = builtin_cells()
    return {"data": names, "count": len(names)}
