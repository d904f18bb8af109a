# The image compose.yaml names, for `docker compose up`. `sgtm up` does not need it.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /sgtm
COPY . .
RUN pip install --no-cache-dir .
ENV MUJOCO_GL=egl
