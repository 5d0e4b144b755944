# ARTEMIS inference service: onnxruntime CPU, the demo bundle baked in, no torch in the image.
# Build: docker build -t artemis-planner .   Run: docker run -p 8000:8000 artemis-planner
# Another bundle: docker run -p 8000:8000 -v /path/to/bundle:/bundle:ro -e ARTEMIS_BUNDLE=/bundle artemis-planner

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY artemis ./artemis
COPY core ./core
COPY world ./world
COPY model ./model
COPY export ./export
COPY service ./service
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --upgrade pip \
 && /opt/venv/bin/pip install '.[serve]' \
 && /opt/venv/bin/python -c "import importlib.util as u, sys; sys.exit(u.find_spec('torch') is not None)"

FROM python:3.11-slim AS runtime
RUN useradd --system --uid 10001 --no-create-home --shell /usr/sbin/nologin artemis
COPY --from=build /opt/venv /opt/venv
COPY bundles/artemis-demo /opt/artemis/bundles/artemis-demo
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    ARTEMIS_BUNDLE=/opt/artemis/bundles/artemis-demo \
    ARTEMIS_HOST=0.0.0.0 \
    ARTEMIS_PORT=8000
USER artemis
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('ARTEMIS_PORT', '8000'), timeout=2)"]
CMD ["artemis", "serve"]
