# One image for every firebim service; the command picks the service:
#   docker run firebim serve segment
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 ffmpeg libgomp1 make \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY requirements.txt pyproject.toml Makefile ./
RUN pip install --no-cache-dir -r requirements.txt
COPY proto proto
COPY tools tools
COPY services services
COPY models models
COPY scenes scenes
RUN pip install --no-cache-dir --no-deps -e . && python tools/gen_proto.py
RUN useradd --uid 10001 --create-home firebim && mkdir -p /var/lib/firebim && chown firebim /var/lib/firebim
USER 10001
ENV FIREBIM__STORE__ROOT=/var/lib/firebim/store \
    FIREBIM__QUEUE__DB_PATH=/var/lib/firebim/queue.sqlite \
    FIREBIM__METRICS_PORT=9464
EXPOSE 9464
ENTRYPOINT ["firebim"]
CMD ["serve", "--help"]
