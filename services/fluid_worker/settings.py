"""Fluid-worker settings (``ARAMIS_FLUID_WORKER_*``)."""

from __future__ import annotations

from pydantic import Field

from shared import topics
from shared.config import ServiceSettings


class FluidWorkerSettings(ServiceSettings):
    fluid_worker_subject: str = Field(
        default=topics.FLUID_GENERALIZE, min_length=1, description="subject the queue group serves"
    )
    fluid_worker_processes: int = Field(
        default=1, ge=1, le=256, description="pool processes: simulations this worker runs at once"
    )
    fluid_worker_backlog: int = Field(
        default=0, ge=0, le=1024, description="requests taken beyond the processes, waiting for one of them"
    )
    fluid_worker_blas_threads: int = Field(default=1, ge=1, le=256, description="BLAS threads per pool process")
    fluid_worker_progress_interval: float = Field(
        default=0.1, gt=0, description="s between two progress messages of one request"
    )
    fluid_worker_stop_grace: float = Field(
        default=8.0, ge=0, description="s running requests get to finish when the worker stops"
    )
