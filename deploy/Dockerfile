# One image for every firebim service; the command picks the service:
#   docker run firebim serve segment
# The image installs the firebim wheel (built in the first stage from the checkout), not the checkout.
FROM python:3.11-slim AS wheel
WORKDIR /src
RUN pip install --no-cache-dir "setuptools>=64" grpcio-tools==1.86.0
COPY pyproject.toml setup.py ./
COPY proto proto
COPY tools/gen_proto.py tools/gen_proto.py
COPY services services
COPY models models
COPY scenes scenes
RUN pip wheel --no-cache-dir --no-deps --no-build-isolation -w /wheels .

FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 ffmpeg libgomp1 \
    && rm -rf /var/lib/apt/lists/*
COPY requirements.txt /tmp/requirements.txt
RUN pip install --no-cache-dir -r /tmp/requirements.txt
COPY --from=wheel /wheels /wheels
RUN pip install --no-cache-dir --no-deps /wheels/*.whl && rm -rf /wheels
RUN useradd --uid 10001 --create-home firebim && mkdir -p /var/lib/firebim && chown firebim /var/lib/firebim
USER 10001
WORKDIR /var/lib/firebim
ENV FIREBIM__STORE__ROOT=/var/lib/firebim/store \
    FIREBIM__QUEUE__DB_PATH=/var/lib/firebim/queue.sqlite \
    FIREBIM__METRICS_PORT=9464
EXPOSE 9464
ENTRYPOINT ["firebim"]
CMD ["serve", "--help"]
