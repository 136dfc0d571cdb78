# One image for both services of docker-compose.yml (sph-server and raytracer).
FROM python:3.11-slim
WORKDIR /opt/keyhole
COPY pyproject.toml README.md ./
COPY protocol protocol
COPY sph_server sph_server
COPY raytracer_client raytracer_client
COPY scenes scenes
RUN pip install --no-cache-dir .
ENV NUMBA_CACHE_DIR=/numba-cache PYTHONUNBUFFERED=1
VOLUME ["/results", "/numba-cache"]
