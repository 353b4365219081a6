"""Frontend settings (``ARAMIS_FRONTEND_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from shared.config import ServiceSettings

WEB_DIR = Path(__file__).resolve().parents[2] / "web"


class FrontendSettings(ServiceSettings):
    frontend_host: str = Field(default="127.0.0.1")
    frontend_port: int = Field(default=8080, ge=0, le=65535)
    frontend_web_dir: Path = Field(default=WEB_DIR, description="static files of the browser UI")
    frontend_upstreams: dict[str, str] = Field(
        default={
            "robot_gateway": "http://127.0.0.1:8082",
            "skill_learning": "http://127.0.0.1:8084",
            "device_sim": "http://127.0.0.1:8090",
        },
        description="service name -> base URL; /api/<name>/<path> is forwarded to <base>/api/<path>",
    )
