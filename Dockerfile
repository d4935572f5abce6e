# skyservo SITL image: the plant and the companion run from the same image (see docker-compose.yml).
# Built and run by users; the project's CI has no Docker engine and checks the compose wiring instead.
FROM python:3.11.7-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# pybullet builds from source on some platforms; opencv-python-headless needs libgl-free libs only.
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/skyservo
COPY pyproject.toml README.md ./
COPY flightcore ./flightcore
COPY sim ./sim
COPY autopilot ./autopilot
COPY companion ./companion
COPY skyservo ./skyservo
COPY scenarios ./scenarios
# The same install as `make venv` (editable, so scenarios/ resolves next to the packages).
RUN python -m pip install -e '.[dev]'

VOLUME ["/runs"]
ENTRYPOINT ["skyservo"]
CMD ["--help"]
