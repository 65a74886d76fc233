# The Zenoh router rndf runs locally (`python -m rndf_protocol.router`), as an image: for machines
# that cannot pull eclipse/zenoh (compose's RNDF_ROUTER_IMAGE takes eclipse/zenoh:1.10.2 instead).
ARG BASE=python:3.11-slim
FROM ${BASE}
WORKDIR /app
COPY protocol /app/protocol
RUN pip install --no-cache-dir /app/protocol && useradd --system --uid 10001 --create-home rndf
USER rndf
COPY deploy/zenoh/router.json5 /etc/zenoh/router.json5
EXPOSE 7447
HEALTHCHECK --interval=5s --timeout=3s --retries=10 CMD ["python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2)"]
# the arguments are zenohd's, so compose runs this image and eclipse/zenoh alike
ENTRYPOINT ["python", "-m", "rndf_protocol.router"]
CMD ["-c", "/etc/zenoh/router.json5"]
