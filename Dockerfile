# One image for every service of docker-compose.yml: the API, the migration, the job runner and the
# Dask scheduler and workers (the same package and numerics everywhere).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    BFD_HOST=0.0.0.0

WORKDIR /srv/bfd
COPY pyproject.toml uv.lock README.md ./
COPY app ./app
COPY workers ./workers
COPY migrations ./migrations
RUN pip install --no-cache-dir uv==0.13.8 \
    && uv export --frozen --no-dev --no-emit-project -o requirements.txt \
    && pip install --no-cache-dir -r requirements.txt \
    && pip install --no-cache-dir --no-deps . \
    && useradd --system --uid 10001 bfd \
    # the block cache's volume takes this directory's owner when it is first mounted
    && mkdir -p /var/cache/bfd && chown bfd /var/cache/bfd
USER bfd
EXPOSE 8000
CMD ["bfd", "serve", "--workers", "2"]
