# Deployment layout: PostgreSQL, NATS with JetStream, one container per service.
# The embedded default (`./dev up`) runs the same services as local processes.
services:
  nats:
    image: nats:2.10
    command: ["-js", "-sd", "/data"]
    volumes: ["nats-data:/data"]
    ports: ["4222:4222"]

  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: aramis
      POSTGRES_PASSWORD: aramis
      POSTGRES_DB: aramis
    volumes: ["pg-data:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U aramis"]
      interval: 2s
      retries: 30

  migrate:
    build: .
    command: ["alembic", "upgrade", "head"]
    environment: &aramis-env
      ARAMIS_NATS_URL: nats://nats:4222
      ARAMIS_DATABASE_URL: postgresql+asyncpg://aramis:aramis@postgres:5432/aramis
      ARAMIS_CELL: aramis
    depends_on:
      postgres: { condition: service_healthy }

  skill_learning:
    build: .
    command: ["python", "-m", "services.skill_learning"]
    environment:
      <<: *aramis-env
      ARAMIS_SKILL_LEARNING_HOST: 0.0.0.0
      ARAMIS_SKILL_LEARNING_PORT: "8084"
    depends_on:
      nats: { condition: service_started }
      migrate: { condition: service_completed_successfully }

  frontend:
    build: .
    command: ["python", "-m", "services.frontend"]
    environment:
      <<: *aramis-env
      ARAMIS_FRONTEND_HOST: 0.0.0.0
      ARAMIS_FRONTEND_PORT: "8080"
      ARAMIS_FRONTEND_UPSTREAMS: '{"skill_learning": "http://skill_learning:8084"}'
    ports: ["8080:8080"]
    depends_on:
      nats: { condition: service_started }
      migrate: { condition: service_completed_successfully }

volumes:
  nats-data:
  pg-data:
