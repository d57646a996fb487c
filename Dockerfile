# sldseg: runs the main job on the bundled demo scene.
FROM python:3.11-slim-bookworm

# open3d links libusb, GL, EGL and X11 at import time (even the CPU build), libgomp for its loops.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libegl1 libx11-6 libgomp1 \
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
