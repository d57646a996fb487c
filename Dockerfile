# sldseg: runs the main job on the bundled demo scene.
FROM python:3.11-slim-bookworm

# open3d needs libusb at import time; libgomp for its parallel loops.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/sldseg
COPY pyproject.toml README.md ./
COPY core ./core
COPY app ./app
COPY assets ./assets
# Editable, so that the bundled assets/ are found beside the code.
RUN pip install --no-cache-dir -e .

EXPOSE 8080
CMD ["sldseg", "serve", "--host", "0.0.0.0", "--port", "8080"]
