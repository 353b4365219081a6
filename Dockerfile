# One image for every ARAMIS service; docker-compose.yml picks the module to run.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY web ./web
COPY migrations ./migrations
COPY alembic.ini ./
RUN pip install --no-cache-dir -e .
ENV ARAMIS_DATA_DIR=/data
VOLUME ["/data"]
