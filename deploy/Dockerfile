# The coordinator, routers and ingest workers (CPU image). Build from the repository root:
#   docker build -f deploy/Dockerfile -t fleet .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/fleet
COPY pyproject.toml README.md ./
COPY fleet fleet
COPY agent agent
COPY learner learner
COPY sim_fleet sim_fleet
RUN pip install --no-cache-dir torch==2.14.1 torchvision==0.29.1 --index-url https://download.pytorch.org/whl/cpu \
 && pip install --no-cache-dir .
RUN useradd --create-home fleet && mkdir -p /srv/fleet && chown fleet /srv/fleet
USER fleet
ENTRYPOINT ["fleet"]
