# ARTEMIS inference service: onnxruntime CPU, the demo bundle baked in, no torch in the image.
# Build: docker build -t artemis-planner .   Run: docker run -p 8000:8000 artemis-planner
# Another bundle: docker run -p 8000:8000 -v /path/to/bundle:/bundle:ro -e ARTEMIS_BUNDLE=/bundle artemis-planner

FROM python:3.11-slim AS build
# The pyproject extra the image serves with. `serve` is onnxruntime's CPU build; another
# runtime build (an execution-provider extra of pyproject.toml) is a --build-arg away. Every
# package the lock names is installed at its locked version (a constraint, so the image gets the
# extra's packages only, not the SDK's); an execution-provider build the lock lacks floats.
ARG SERVE_EXTRA=serve
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY requirements/serve.lock ./requirements/
COPY artemis ./artemis
COPY core ./core
COPY world ./world
COPY model ./model
COPY export ./export
COPY service ./service
COPY navsim_agent ./navsim_agent
COPY sim ./sim
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --quiet -c requirements/serve.lock ".[${SERVE_EXTRA}]" \
 && /opt/venv/bin/python -c "import importlib.util as u, sys; sys.exit(u.find_spec('torch') is not None)"
# Leave out what serving never uses (the runtime stage's selfcheck proves the rest works):
# - pip and setuptools: nothing installs at run time;
# - test suites;
# - onnxruntime's offline tools (quantization, transformers, tools) and libonnxruntime.so, the
#   C-API library for programs that link onnxruntime (the Python module has its own runtime);
# - Pillow's AVIF and WebP codecs and its font rendering (FreeType, HarfBuzz): /plan takes
#   JPEG and PNG only (service/decode.py), which _imaging decodes with libjpeg and zlib.
RUN /opt/venv/bin/pip uninstall --quiet --yes pip setuptools \
 && find /opt/venv -depth -type d -name tests -exec rm -rf {} + \
 && site=$(echo /opt/venv/lib/python3*/site-packages) \
 && rm -rf "$site"/onnxruntime/quantization "$site"/onnxruntime/transformers \
      "$site"/onnxruntime/tools "$site"/onnxruntime/capi/libonnxruntime.so* \
 && rm -f "$site"/PIL/_avif.* "$site"/PIL/_webp.* "$site"/PIL/_imagingft.* \
      "$site"/pillow.libs/libavif-* "$site"/pillow.libs/libwebp* "$site"/pillow.libs/libsharpyuv-* \
      "$site"/pillow.libs/libfreetype-* "$site"/pillow.libs/libharfbuzz-* \
      "$site"/pillow.libs/libpng16-* "$site"/pillow.libs/libbrotli*

FROM python:3.11-slim AS runtime
RUN useradd --uid 10001 --no-create-home --shell /usr/sbin/nologin artemis
COPY --from=build /opt/venv /opt/venv
COPY bundles/artemis-demo /opt/artemis/bundles/artemis-demo
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    ARTEMIS_BUNDLE=/opt/artemis/bundles/artemis-demo \
    ARTEMIS_HOST=0.0.0.0 \
    ARTEMIS_PORT=8000
RUN python -m artemis.service.selfcheck
USER artemis
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('ARTEMIS_PORT', '8000'), timeout=2)"]
CMD ["artemis", "serve"]
