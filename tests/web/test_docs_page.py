"""A service's API docs in a real browser (headless Chromium), through the frontend, with no internet needed.

The simulated cell (``device_sim``) and the frontend run on free ports in
this process; Chromium loads ``/api/device_sim/docs`` from the frontend,
which serves the page and Swagger UI's assets itself and the document
rewritten for the door. Swagger UI renders an operation (``opblock``) only
once its script ran and the document loaded, so finding the operations in
the DOM shows both came from the frontend's origin.
"""

from __future__ import annotations

import re
from pathlib import Path

from services.device_sim.main import create_app as create_sim
from services.device_sim.settings import DeviceSimSettings
from services.frontend.main import create_app as create_frontend
from services.frontend.settings import FrontendSettings
from tests.services.serving import serving
from tests.web.browser import dump_dom, needs_chromium

pytestmark = needs_chromium


def _dom(url: str, profile: Path) -> str:
    # Let the page fetch its script and the document and render before the DOM is dumped.
    return dump_dom(url, profile, budget_ms=10000)


def test_a_services_docs_render_through_the_frontend(tmp_path: Path, nats_url: str) -> None:
    sim = create_sim(DeviceSimSettings(data_dir=tmp_path / "sim", device_sim_ephemeral=True))
    with serving(sim) as sim_url:
        settings = FrontendSettings(
            data_dir=tmp_path / "frontend", nats_url=nats_url, frontend_upstreams={"device_sim": sim_url}
        )
        with serving(create_frontend(settings)) as url:
            service_dom = _dom(f"{url}/api/device_sim/docs", tmp_path / "chromium")
            own_dom = _dom(f"{url}/docs", tmp_path / "chromium")
    assert 'class="opblock' in service_dom, service_dom[-2000:]
    rendered = set(re.findall(r'data-path="([^"]+)"', service_dom))
    # The paths as the door reaches them: no /api prefix (the servers entry carries /api/device_sim).
    assert "/devices/{name}/faults" in rendered and not any(p.startswith("/api/") for p in rendered), rendered
    assert "/api/device_sim" in service_dom
    assert 'class="opblock' in own_dom and 'data-path="/api/cell"' in own_dom, own_dom[-2000:]
