# The image compose.yaml names, for `docker compose up`. `sgtm up` does not need it.
# Checked statically by tests/test_packaging.py: no container engine runs here or in CI, so
# nothing here has built this image.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 1000 sgtm
WORKDIR /sgtm
# torch from PyTorch's CPU index, at pyproject.toml's pin (PyPI's Linux torch is the multi-GB CUDA build)
RUN pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
# the other dependencies from pyproject.toml alone, before the source: a change of the source
# reuses these layers
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install --no-cache-dir -r /tmp/requirements.txt
COPY . .
RUN pip install --no-cache-dir --no-deps . && mkdir -p /sgtm/runs && chown sgtm /sgtm/runs
USER sgtm
ENV MUJOCO_GL=egl
# compose.yaml's recorder writes runs/ (here /sgtm/runs), which compose mounts as the `runs` volume
VOLUME ["/sgtm/runs"]
