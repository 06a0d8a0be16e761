# Stand-in for python:3.11-slim-bookworm, from Debian packages: python3 (3.11), venv, pip, the C
# headers, `python` on PATH; no compiler (as the real image).
ARG DEBIAN_IMAGE
FROM ${DEBIAN_IMAGE}
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
       python3 python3-venv python3-pip python3-dev python-is-python3 ca-certificates \
    && rm -rf /var/lib/apt/lists/*
CMD ["python3"]
