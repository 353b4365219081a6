# One image for every ARAMIS service; docker-compose.yml picks the module each container runs.
# The environment is exactly uv.lock's (`uv sync --locked`), installed as a wheel (not editable),
# in a slim base, and the services run as an unprivileged user.

FROM python:3.11-slim AS build
ENV UV_PROJECT_ENVIRONMENT=/opt/aramis UV_PYTHON_DOWNLOADS=never UV_COMPILE_BYTECODE=1 UV_LINK_MODE=copy
COPY tools/uv-requirements.txt /tmp/uv-requirements.txt
RUN pip install --no-cache-dir --require-hashes --no-deps -r /tmp/uv-requirements.txt
WORKDIR /src
# The dependencies first, in a layer of their own: a change to the code does not reinstall them.
COPY pyproject.toml uv.lock README.md ./
RUN uv sync --locked --no-install-project --no-editable --no-cache
COPY shared ./shared
COPY services ./services
RUN uv sync --locked --no-editable --no-cache

FROM python:3.11-slim
RUN useradd --system --uid 10001 --user-group --home-dir /data --no-create-home aramis \
    && mkdir -p /data && chown aramis:aramis /data
COPY --from=build /opt/aramis /opt/aramis
WORKDIR /app
COPY web ./web
COPY migrations ./migrations
COPY alembic.ini ./
ENV PATH=/opt/aramis/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    ARAMIS_DATA_DIR=/data \
    ARAMIS_MIGRATIONS_DIR=/app/migrations \
    ARAMIS_FRONTEND_WEB_DIR=/app/web
USER aramis
VOLUME ["/data"]
EXPOSE 8080
CMD ["python", "-m", "services.frontend"]
