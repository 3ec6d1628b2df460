# A slim image of the service, installed exactly as ./dev.sh does (same pins).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    WINNOW_HOST=0.0.0.0 WINNOW_PORT=8000 WINNOW_DATA_DIR=/data

WORKDIR /app
COPY constraints.txt pyproject.toml README.md alembic.ini ./
COPY service ./service
COPY migrations ./migrations
COPY clients ./clients
RUN pip install --no-cache-dir -c constraints.txt . ./clients \
    && useradd --system --create-home winnow \
    && mkdir -p /data && chown winnow /data

USER winnow
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health')"
CMD ["winnow", "serve"]
