# rndf-grasp: the wire contract plus this service's own dependencies, nothing else.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libgl1 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY protocol /app/protocol
COPY services/grasp /app/services/grasp

RUN pip install --no-cache-dir /app/protocol /app/services/grasp
ENV RNDF_ZENOH_CONNECT=tcp/router:7447
HEALTHCHECK --interval=10s --timeout=5s --retries=6 CMD ["python", "-m", "rndf_protocol.health", "grasp"]
CMD ["rndf-grasp"]
