# The stabplat gateway: `stabplat run` on the built-in simulator by default, or on a serial
# port mapped into the container (see compose.yaml). Build from the repository root:
#   docker build -f docker/Dockerfile -t stabplat .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    STABPLAT_CONFIG_FILE=/data/stabplat.toml \
    STABPLAT_HTTP__HOST=0.0.0.0 \
    NUMBA_CACHE_DIR=/var/cache/stabplat/numba

WORKDIR /app

# Dependencies first (cached while only the sources change), then the packages.
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY simulator ./simulator
COPY estimator ./estimator
COPY gateway ./gateway
COPY examples ./examples
RUN pip install --no-cache-dir ".[security]" \
    && useradd --create-home --uid 10001 --groups dialout stabplat \
    && mkdir -p /data "$NUMBA_CACHE_DIR" \
    && chown stabplat:stabplat /data "$NUMBA_CACHE_DIR"

USER 10001
# Compile the jitted kernels into the image (site-packages is read-only to the user, hence
# NUMBA_CACHE_DIR): a fresh container starts in under a second instead of about ten.
RUN python -c "from estimator import make_estimator; from gateway.pipeline import warm_up_kernels; from simulator.offline import simulate; warm_up_kernels(lambda r: make_estimator('stabplat', rate_hz=r)); simulate('static', 0.5, 1)"
VOLUME ["/data"]
EXPOSE 8000 7447

# 200 only when the link is up and telemetry flows (see docs/gateway.md, "Health").
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2).status == 200 else 1)"]

ENTRYPOINT ["stabplat", "run"]
CMD []
