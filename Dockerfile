# vcmrig runtime image: one container per process (rig, controller, estimator, recorder, API,
# Rerun logger), client mode through the official Zenoh router image (see docker-compose.yml).
#
# Three stages: the dashboard is built with node, the wheel is built from the checkout, and the
# final image installs the wheel only (non-editable, no source tree): the shipped configuration
# (config/vcmrig.toml, config/zenoh/*.json5, config/scenarios) is package data inside the wheel
# (services/vcmrig/config is a symlink to config/). tests/runtime/test_installed.py builds the
# same wheel, installs it into a fresh virtualenv outside the checkout and runs it from there.

FROM node:20-slim AS web
WORKDIR /web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund --loglevel=error
COPY web/build.mjs ./
COPY web/src ./src
RUN npm run build

FROM python:3.11-slim AS wheel
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY services ./services
COPY config ./config
RUN pip wheel --no-deps -w /dist .

FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
COPY --from=wheel /dist /tmp/dist
RUN pip install /tmp/dist/*.whl && rm -rf /tmp/dist \
    && python -c "import vcmrig.settings as s; assert s.CHECKOUT_ROOT is None; s.load_settings()"
# the dashboard the API serves at / (an installed API has no checkout to find web/dist in)
COPY --from=web /web/dist /opt/vcmrig/web/dist
ENV VCMRIG_API__STATIC_DIR=/opt/vcmrig/web/dist
# recordings (SQLite) and experiment results: recorder.data_dir, a named volume in compose
ENV VCMRIG_RECORDER__DATA_DIR=/var/lib/vcmrig
RUN mkdir -p /var/lib/vcmrig
WORKDIR /var/lib/vcmrig

# defaults: the packaged config/vcmrig.toml; layer a file with VCMRIG_CONFIG (compose mounts the
# checkout's config/vcmrig.toml) and override keys with VCMRIG_<SECTION>__<KEY>
ENTRYPOINT []
CMD ["vcmrig", "--help"]
