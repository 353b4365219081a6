"""Steps the gateway tests share."""

from __future__ import annotations

from services.robot_gateway.arm import ArmRuntime
from services.robot_gateway.gateway import Gateway
from tests.waiting import wait_for


async def homed(gw: Gateway, name: str = "arm1") -> ArmRuntime:
    """Enable ``name`` and home it; its runtime once it stands homed."""
    rt = gw.arm(name)
    await rt.enable()
    await rt.home()
    await wait_for(lambda: rt.sm.is_homed and not rt.sm.is_busy, f"{name} homed")
    return rt
