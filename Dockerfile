# skyservo SITL images, one Dockerfile, three stages (docker-compose.yml builds the two targets):
#   companion : a plain install (numpy, OpenCV headless, pymavlink, zenoh, pyserial): the
#               companion process only; no PyBullet, no build tools. `--target companion`.
#   wheels    : PyBullet as a wheel (a binary one where PyPI has it, else built here with the
#               compiler, which stays in this stage).
#   plant     : the companion image plus the `sim` and `dev` extras, the same install as
#               `make venv`: the plant, run, report, export, video. The default target.
# Measured build times: README "docker compose"; the CI builds and flies both (tests/e2e/test_docker.py).
FROM python:3.11.7-slim-bookworm AS companion

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

WORKDIR /opt/skyservo
COPY pyproject.toml README.md ./
COPY flightcore ./flightcore
COPY sim ./sim
COPY autopilot ./autopilot
COPY companion ./companion
COPY skyservo ./skyservo
COPY scenarios ./scenarios
# Editable, so scenarios/ resolves next to the packages.
RUN python -m pip install --quiet -e .

VOLUME ["/runs"]
ENTRYPOINT ["skyservo"]
CMD ["--help"]

FROM python:3.11.7-slim-bookworm AS wheels
WORKDIR /wheels
COPY pyproject.toml /tmp/pyproject.toml
# pyproject.toml's pybullet requirement; the compiler only where no binary wheel exists.
RUN spec=$(python -c "import tomllib; print(next(d for d in tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']['optional-dependencies']['sim'] if d.startswith('pybullet')))") \
 && { python -m pip wheel --quiet --no-deps --only-binary :all: --wheel-dir /wheels "$spec" \
      || { apt-get update \
           && apt-get install -y --no-install-recommends build-essential \
           && python -m pip wheel --quiet --no-deps --wheel-dir /wheels "$spec"; }; }

FROM companion AS plant
COPY --from=wheels /wheels /wheels
RUN python -m pip install --quiet --find-links /wheels -e '.[dev,sim]' \
 && rm -rf /wheels
