# The csplan service: REST API and the 3D designer. Not built on the project's machines (no Docker
# engine there); it uses the same install (pip install .) and start (csplan serve) commands as `make run`.
FROM python:3.11-slim AS base

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# A C compiler for the planner's severity kernels (planner/native.py compiles them once per slot
# layout; without one the planner falls back to CasADi's SX machine, which is slower).
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*

# 1. Dependencies in their own layer: rebuilt only when pyproject.toml changes.  With the extras a
#    workshop uses: CommonRoad import/export (the designer's Library tab, POST /api/scenarios/import)
#    and Dask (sweeps on a cluster), as `make run` installs them.
COPY pyproject.toml README.md ./
RUN mkdir -p planner app \
 && touch planner/__init__.py app/__init__.py \
 && pip install '.[commonroad,dask]' \
 && pip uninstall -y csplan \
 && rm -rf planner app build *.egg-info

# 2. The code and the built-in scenarios.
COPY planner ./planner
COPY app ./app
COPY scenarios ./scenarios
COPY static ./static
RUN pip install --no-deps . && rm -rf build *.egg-info

# 3. Run as an unprivileged user; the database lives on a volume.  The built-in scenarios' kernels
#    are compiled into the image (csplan warmup), so the first plan of a fresh container finds them;
#    kernels of other layouts are added to the same folder at run time.
RUN useradd --system --uid 10001 --home-dir /app --shell /usr/sbin/nologin csplan \
 && mkdir -p /data /opt/csplan/kernels && chown -R csplan /data /opt/csplan
USER csplan
ENV CSPLAN_CACHE_DIR=/opt/csplan
RUN CSPLAN_SCENARIOS_DIR=/app/scenarios csplan warmup
VOLUME ["/data"]

ENV CSPLAN_HOST=0.0.0.0 \
    CSPLAN_PORT=8000 \
    CSPLAN_DATABASE_URL=sqlite:////data/csplan.sqlite3 \
    CSPLAN_SCENARIOS_DIR=/app/scenarios \
    CSPLAN_STATIC_DIR=/app/static \
    CSPLAN_VISER_PORT=8001
# 8000: the API and the designer's page; 8001: the designer's websocket (viser)
EXPOSE 8000 8001

HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD python -c "import os, sys, urllib.request; u = 'http://127.0.0.1:%s/api/health' % os.environ.get('CSPLAN_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(u, timeout=4).status == 200 else 1)"

CMD ["csplan", "serve"]
