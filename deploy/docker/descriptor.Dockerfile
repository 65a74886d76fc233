# rndf-descriptor: the wire contract plus this service's own dependencies, nothing else.
# BASE: python:3.11-slim where a registry can be pulled from; `make compose-check` builds one from
# Debian packages (rndf_harness/compose_check.py) and passes it here.
ARG BASE=python:3.11-slim

# torch as `rndf up` pins it, in a stage of its own so that the wheel it came from stays out of
# the image. TORCH: cpu (default) takes the CPU build from deploy/wheels (which `make
# compose-check` fills with the wheel pip resolves here) or from TORCH_INDEX_URL (e.g.
# https://download.pytorch.org/whl/cpu); cuda takes PyPI's CUDA build, for the gpu profile.
FROM ${BASE} AS torch
ARG TORCH=cpu
ARG TORCH_INDEX_URL=""
COPY deploy/wheels /tmp/wheels
RUN if [ "$TORCH" = cuda ]; then pip install --no-cache-dir --target /opt/torch torch==2.13.0; \
    else pip install --no-cache-dir --target /opt/torch --find-links /tmp/wheels \
      ${TORCH_INDEX_URL:+--index-url $TORCH_INDEX_URL --extra-index-url https://pypi.org/simple} 'torch==2.13.0+cpu'; fi

FROM ${BASE}
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libgl1 libegl1 libglib2.0-0 && rm -rf /var/lib/apt/lists/*
COPY --from=torch /opt/torch /opt/torch
ENV PYTHONPATH=/opt/torch
WORKDIR /app
COPY protocol /app/protocol
COPY services/descriptor /app/services/descriptor
RUN pip install --no-cache-dir /app/protocol /app/services/descriptor && useradd --system --uid 10001 --create-home rndf
USER rndf
ENV RNDF_ZENOH_CONNECT=tcp/router:7447
HEALTHCHECK --interval=10s --timeout=5s --retries=6 CMD ["python", "-m", "rndf_protocol.health", "descriptor"]
CMD ["rndf-descriptor"]
