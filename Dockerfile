# vcmrig runtime image: one container per process (rig, controller, estimator, API), client mode
# through the official Zenoh router image (see docker-compose.yml).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/vcmrig
COPY pyproject.toml README.md ./
COPY services ./services
COPY config ./config
RUN pip install .

# every process reads /opt/vcmrig/config/vcmrig.toml; override keys with VCMRIG_<SECTION>__<KEY>
ENTRYPOINT []
CMD ["vcmrig", "--help"]
