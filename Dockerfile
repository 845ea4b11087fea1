# couchtrack server image: builds the package and runs `couchtrack serve`.
#
#   docker build -t couchtrack .
#   docker run --rm -p 8000:8000 -p 8080:8080 -v couchtrack-data:/data \
#       -e COUCHTRACK_INSECURE_HTTP=1 couchtrack              # plain HTTP, on purpose
#   docker run --rm -p 8000:8000 -p 8080:8080 -v couchtrack-data:/data -v /etc/couchtrack/tls:/tls:ro \
#       -e COUCHTRACK_TLS_CERTFILE=/tls/cert.pem -e COUCHTRACK_TLS_KEYFILE=/tls/key.pem couchtrack
#
# The bind address comes from COUCHTRACK_HOST (0.0.0.0 here, so the published port reaches
# it); a non-loopback bind needs TLS or the explicit COUCHTRACK_INSECURE_HTTP=1.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY control_core control_core
COPY server server
COPY profiles profiles
COPY web web
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /dist .

FROM python:3.11-slim
RUN useradd --create-home --uid 1000 couchtrack && mkdir /data && chown couchtrack /data
COPY --from=build /dist/*.whl /tmp/
RUN pip install --no-cache-dir /tmp/*.whl && rm /tmp/*.whl
USER couchtrack
ENV COUCHTRACK_HOST=0.0.0.0 \
    COUCHTRACK_PORT=8000 \
    COUCHTRACK_VISER_PORT=8080 \
    COUCHTRACK_DATA_DIR=/data \
    PYTHONUNBUFFERED=1
VOLUME /data
EXPOSE 8000 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s CMD ["python", "-c", \
    "import os, ssl, urllib.request as r; s = 'https' if os.environ.get('COUCHTRACK_TLS_CERTFILE') else 'http'; r.urlopen(f'{s}://127.0.0.1:{os.environ[\"COUCHTRACK_PORT\"]}/api/health', timeout=2, context=ssl._create_unverified_context())"]
CMD ["couchtrack", "serve"]
