# rndf-solver: the wire contract plus this service's own dependencies, nothing else.
FROM python:3.11-slim

WORKDIR /app
COPY protocol /app/protocol
COPY services/solver /app/services/solver
# torch 2.13.0; pass --build-arg PIP_EXTRA_INDEX_URL=<a CPU wheel index> for a small CPU-only image
ARG PIP_EXTRA_INDEX_URL=""
RUN pip install --no-cache-dir torch==2.13.0
RUN pip install --no-cache-dir /app/protocol /app/services/solver
ENV RNDF_ZENOH_CONNECT=tcp/router:7447
HEALTHCHECK --interval=10s --timeout=5s --retries=6 CMD ["python", "-m", "rndf_protocol.health", "solver"]
CMD ["rndf-solver"]
