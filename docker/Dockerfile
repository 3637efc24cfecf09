# objmap: the API and the worker in one image.
#
#   docker build -f docker/Dockerfile -t objmap .      (the build context is the repository root)
#   docker run -p 8000:8000 -v objmap-data:/data objmap                      (SQLite in /data)
#   docker run ... objmap objmap worker                                      (a worker process)
#
# See docker/compose.yaml for PostgreSQL, a one-shot migration, the API and workers.

FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OBJMAP_DATA_DIR=/data

# libusb-1.0-0: the system library open3d (the geometric step) needs on Debian
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 \
    && rm -rf /var/lib/apt/lists/*

RUN useradd --system --uid 10001 --user-group --home-dir /data --no-create-home objmap \
    && mkdir /data && chown objmap:objmap /data

# the installed package is complete (migrations included): the sources are not kept
COPY pyproject.toml README.md /src/
COPY app /src/app
COPY migrations /src/migrations
RUN cd /src && pip install '.[geometry]' && cd / && rm -rf /src

USER objmap
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000

CMD ["objmap", "serve", "--host", "0.0.0.0", "--port", "8000"]
