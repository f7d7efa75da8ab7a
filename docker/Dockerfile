# syntax=docker/dockerfile:1
# The MultiCal service image: API (`multical serve`), workers (`multical worker`) and
# migrations (`multical admin migrate`) all run from it; docker/compose.yaml is the plant.
#   docker build -f docker/Dockerfile -t multical .        (from the repository root)
#   docker run -p 8000:8000 -e MULTICAL_SECRET_KEY=... -v multical:/var/lib/multical multical
# Alone it is the embedded default: SQLite and the task queue in /var/lib/multical, the
# consumer inside the server process, migrations on start.
ARG PYTHON_VERSION=3.11

FROM python:${PYTHON_VERSION}-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
WORKDIR /src
# the service's runtime at the locked versions, every file checked against the lock's hashes
# (requirements/service.lock, `make lock`); its own layer, rebuilt only when the lock changes
COPY requirements/service.lock ./requirements/
RUN /opt/venv/bin/pip install --require-hashes -r requirements/service.lock
# the project as a built wheel, not editable: the wheel carries the dashboard's templates and
# static assets, the migrations and alembic.ini (pyproject.toml's package-data and
# data-files; app/migrate.py finds them in /opt/venv/share/multical); --no-deps: the lock
# above is the whole runtime
COPY pyproject.toml README.md alembic.ini ./
COPY multical ./multical
COPY app ./app
COPY migrations ./migrations
RUN /opt/venv/bin/pip wheel --no-deps . -w /tmp/wheels \
 && /opt/venv/bin/pip install --no-deps /tmp/wheels/*.whl

FROM python:${PYTHON_VERSION}-slim
RUN groupadd --system --gid 10001 multical \
 && useradd --system --uid 10001 --gid multical --home-dir /var/lib/multical --create-home \
      --shell /usr/sbin/nologin multical
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    MULTICAL_ENVIRONMENT=production \
    MULTICAL_DATA_DIR=/var/lib/multical \
    MULTICAL_HOST=0.0.0.0 \
    MULTICAL_PORT=8000
USER multical:multical
WORKDIR /var/lib/multical
VOLUME ["/var/lib/multical"]
EXPOSE 8000
# the viewer (viser) listens on 127.0.0.1 inside the container; only /viser/ behind the login
# reaches it. Workers override this healthcheck in compose.yaml (`... healthcheck worker`).
HEALTHCHECK --interval=15s --timeout=5s --start-period=40s --retries=3 \
    CMD ["python", "-m", "app.system.healthcheck", "api"]
CMD ["multical", "serve"]
