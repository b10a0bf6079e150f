# CPU image for ddt-lightning: trains the CartPole reward tree by default; see docs/docker.md.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

RUN useradd --create-home --uid 1000 ddt
WORKDIR /workspace

COPY pyproject.toml README.md constraints.txt ./
COPY ddt_lightning ./ddt_lightning
COPY configs ./configs
COPY sweeps ./sweeps

# torch and torchvision are installed as a matching pair first; the package and its extras follow, each held to
# the versions CI tested (constraints.txt). The project itself ("." with its extras) has no version to pin, hence
# DL3013 is ignored for this line.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir torch==2.14.1 torchvision==0.29.1 -c constraints.txt \
    && pip install --no-cache-dir ".[dev]" -c constraints.txt

RUN mkdir -p /workspace/mlruns && chown -R ddt:ddt /workspace
USER 1000:1000
VOLUME ["/workspace/mlruns"]
EXPOSE 5000

CMD ["ddt-lightning", "fit", "--config", "configs/cartpole.yaml"]
