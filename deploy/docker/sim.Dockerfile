# rndf-sim: the wire contract plus this service's own dependencies, nothing else.
# BASE: python:3.11-slim where a registry can be pulled from; `make compose-check` builds one from
# Debian packages (rndf_harness/compose_check.py) and passes it here.
ARG BASE=python:3.11-slim
FROM ${BASE}
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libgl1 libegl1 libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY protocol /app/protocol
COPY services/sim /app/services/sim
RUN pip install --no-cache-dir /app/protocol /app/services/sim && useradd --system --uid 10001 --create-home rndf
USER rndf
ENV RNDF_ZENOH_CONNECT=tcp/router:7447
HEALTHCHECK --interval=10s --timeout=5s --retries=6 CMD ["python", "-m", "rndf_protocol.health", "sim"]
CMD ["rndf-sim"]
