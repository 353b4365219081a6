# The deployment layout: NATS with JetStream, PostgreSQL, the migration job and one container per
# service, all from one image (Dockerfile). Written by `aramis compose > docker-compose.yml` from
# services/topology.py, the description `aramis up` starts the embedded system from: change that
# module, not this file (tests/services/test_topology.py fails when the two differ).
name: aramis
services:
  nats:
    image: nats:2.15.1-alpine
    command: [-js, -sd, /data, -m, '8222']
    volumes: ['nats-data:/data']
    healthcheck:
      test: [CMD, wget, -q, -O, /dev/null, 'http://127.0.0.1:8222/healthz?js-enabled-only=true']
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s
    restart: unless-stopped
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: aramis
      POSTGRES_PASSWORD: aramis
      POSTGRES_DB: aramis
    volumes: ['pg-data:/var/lib/postgresql/data']
    healthcheck:
      test: [CMD-SHELL, pg_isready -U aramis -d aramis]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s
    restart: unless-stopped
  migrate:
    image: aramis:0.1.0
    build: .
    command: [alembic, upgrade, head]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
    depends_on:
      postgres:
        condition: service_healthy
    restart: on-failure
  device_sim:
    image: aramis:0.1.0
    build: .
    command: [python, -m, services.device_sim]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
      ARAMIS_DEVICE_SIM_PORT: '8090'
      ARAMIS_DEVICE_SIM_HOST: 0.0.0.0
    volumes: ['aramis-data:/data']
    depends_on:
      nats:
        condition: service_healthy
    healthcheck:
      test: [CMD, python, -m, services.healthcheck, device_sim]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
      start_interval: 2s
    restart: unless-stopped
  robot_gateway:
    image: aramis:0.1.0
    build: .
    command: [python, -m, services.robot_gateway]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
      ARAMIS_ROBOT_GATEWAY_PORT: '8082'
      ARAMIS_ROBOT_GATEWAY_HOST: 0.0.0.0
    volumes: ['aramis-data:/data']
    depends_on:
      nats:
        condition: service_healthy
      device_sim:
        condition: service_healthy
        restart: true
    healthcheck:
      test: [CMD, python, -m, services.healthcheck, robot_gateway]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
      start_interval: 2s
    restart: unless-stopped
    network_mode: service:device_sim
  frontend:
    image: aramis:0.1.0
    build: .
    command: [python, -m, services.frontend]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
      ARAMIS_FRONTEND_PORT: '8080'
      ARAMIS_FRONTEND_HOST: 0.0.0.0
      ARAMIS_FRONTEND_UPSTREAMS: '{"device_sim": "http://device_sim:8090", "planner": "http://planner:8086", "robot_gateway":
        "http://device_sim:8082", "skill_learning": "http://skill_learning:8084"}'
      ARAMIS_FRONTEND_WEB_DIR: /app/web
    volumes: ['aramis-data:/data']
    depends_on:
      nats:
        condition: service_healthy
      robot_gateway:
        condition: service_started
    healthcheck:
      test: [CMD, python, -m, services.healthcheck, frontend]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
      start_interval: 2s
    restart: unless-stopped
    ports: ['8080:8080']
  skill_learning:
    image: aramis:0.1.0
    build: .
    command: [python, -m, services.skill_learning]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
      ARAMIS_SKILL_LEARNING_PORT: '8084'
      ARAMIS_SKILL_LEARNING_HOST: 0.0.0.0
      ARAMIS_SKILL_LEARNING_PLANNER_URL: http://planner:8086
    volumes: ['aramis-data:/data']
    depends_on:
      nats:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
      frontend:
        condition: service_started
    healthcheck:
      test: [CMD, python, -m, services.healthcheck, skill_learning]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
      start_interval: 2s
    restart: unless-stopped
  planner:
    image: aramis:0.1.0
    build: .
    command: [python, -m, services.planner]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
      ARAMIS_PLANNER_PORT: '8086'
      ARAMIS_PLANNER_HOST: 0.0.0.0
      ARAMIS_PLANNER_GATEWAY_URL: http://device_sim:8082
      ARAMIS_PLANNER_SKILL_LEARNING_URL: http://skill_learning:8084
    volumes: ['aramis-data:/data']
    depends_on:
      nats:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
      skill_learning:
        condition: service_started
    healthcheck:
      test: [CMD, python, -m, services.healthcheck, planner]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
      start_interval: 2s
    restart: unless-stopped
  fluid_worker:
    image: aramis:0.1.0
    build: .
    command: [python, -m, services.fluid_worker]
    environment:
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
      ARAMIS_DATA_DIR: /data
    volumes: ['aramis-data:/data']
    depends_on:
      nats:
        condition: service_healthy
      planner:
        condition: service_started
    healthcheck:
      test: [CMD, python, -m, services.healthcheck, fluid_worker]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s
      start_interval: 2s
    restart: unless-stopped
volumes:
  nats-data: {}
  pg-data: {}
  aramis-data: {}
