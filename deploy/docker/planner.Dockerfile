# rndf-planner: the wire contract plus this service's own dependencies, nothing else.
FROM python:3.11-slim

WORKDIR /app
COPY protocol /app/protocol
COPY services/planner /app/services/planner

RUN pip install --no-cache-dir /app/protocol /app/services/planner
ENV RNDF_ZENOH_CONNECT=tcp/router:7447
HEALTHCHECK --interval=10s --timeout=5s --retries=6 CMD ["python", "-m", "rndf_protocol.health", "planner"]
CMD ["rndf-planner"]
