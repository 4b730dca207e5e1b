# intentd: daemon, router, robot adapter and sources in one image (the command selects the role).
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MUJOCO_GL=osmesa
# libosmesa6/libgl1: offscreen MuJoCo rendering for the robot adapter's --record.
RUN apt-get update && apt-get install -y --no-install-recommends libosmesa6 libgl1 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/intentd
COPY pyproject.toml README.md config.yaml ./
COPY daemon ./daemon
COPY adapters ./adapters
RUN pip install --no-cache-dir .
RUN useradd --system --home /var/lib/intentd --create-home intentd
USER intentd
WORKDIR /var/lib/intentd
ENTRYPOINT ["intentd"]
CMD ["run", "--config", "/opt/intentd/config.yaml"]
