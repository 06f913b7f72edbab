# syntax=docker/dockerfile:1
# crossgen service image: the REST API (crossgen serve) or a redis worker (crossgen worker).
# Build from the repository root:  docker build -f docker/Dockerfile -t crossgen .
# The runtime stage carries no torch and no compiler; it runs as an unprivileged user.

FROM python:3.11-slim AS build
WORKDIR /src
# the context is filtered by docker/Dockerfile.dockerignore (no .venv, data or tests)
COPY . /src
RUN mkdir -p /src/models && sh docker/install.sh build /src /wheels

FROM python:3.11-slim AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    CROSSGEN_DATA_DIR=/data \
    CROSSGEN_PORT=8000 \
    CROSSGEN_HOST=0.0.0.0 \
    NUMBA_CACHE_DIR=/tmp/numba-cache
COPY --from=build /wheels /wheels
COPY --from=build /src/models /src/models
COPY docker/install.sh /usr/local/share/crossgen/install.sh
COPY docker/healthcheck.py /usr/local/share/crossgen/healthcheck.py
RUN sh /usr/local/share/crossgen/install.sh runtime /src /wheels \
    && rm -rf /wheels /src \
    && useradd --create-home --uid 10001 crossgen \
    && mkdir -p /data && chown crossgen /data
USER crossgen
WORKDIR /home/crossgen
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=6s --start-period=20s --retries=3 \
    CMD ["python", "/usr/local/share/crossgen/healthcheck.py"]
CMD ["crossgen", "serve"]
