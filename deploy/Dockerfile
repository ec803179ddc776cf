# Placeit service image: the `placeit` CLI (worker daemon, batch runner, REST API) with
# Ray, PostgreSQL drivers and the engine. Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t placeit:latest .
#
# The same image runs every role (see deploy/compose.yaml): `placeit worker`,
# `placeit batch …`, `placeit serve` and the Ray head/worker nodes (`ray start …`).

FROM python:3.11-slim AS build
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY services ./services
# Wheels for the project and every dependency (pybullet may build from source).
# ray[default] adds the dashboard and its Jobs API, which `ray job submit` needs.
RUN pip install --no-cache-dir --upgrade pip wheel \
    && pip wheel --no-cache-dir --wheel-dir /wheels ".[all]" "ray[default]>=2.9"

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PLACEIT_DATA_DIR=/data \
    PLACEIT_CACHE_DIR=/data/cache \
    RAY_USAGE_STATS_ENABLED=0
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir --no-index --find-links /wheels "placeit[all]" "ray[default]" \
    && rm -rf /wheels \
    && useradd --create-home --uid 1000 --shell /usr/sbin/nologin placeit \
    && mkdir -p /data /config \
    && chown placeit:placeit /data /config
USER placeit
WORKDIR /home/placeit
VOLUME ["/data"]
# REST API (placeit serve) and the Ray dashboard / Jobs API.
EXPOSE 8000 8265
ENTRYPOINT ["placeit"]
CMD ["worker"]
