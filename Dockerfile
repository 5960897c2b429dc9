# selfosc-mav as a BlueOS extension: `selfosc-mav serve`, the web page to tune heading and depth (README,
# "Web page (selfosc-mav serve)"). Build: docker build -t selfosc-mav . (multi-arch: docker buildx build
# --platform linux/arm/v7,linux/arm64/v8,linux/amd64 ...).
#
# Network: the container shares the vehicle's network (permissions: NetworkMode host), so
#  * MAVLink comes from a BlueOS "MAVLink Endpoints" entry of type UDP Client to 127.0.0.1:14551, which the
#    service listens on (SELFOSC_CONNECT);
#  * the page is on the vehicle's port 9180 (SELFOSC_HTTP): http://192.168.2.2:9180/ and the BlueOS sidebar.
#    Not 8088, the service's own default: on BlueOS that port is the terminal (ttyd, BlueOS core/compose).
# Runs, reports, plots and backups live in the named volume selfosc-mav-data at /data (kept across updates).
# BlueOS's sidebar finds the page by GET /register_service and frames it at /extensionv2/selfoscmav/.
#
# Who publishes the image is not known here, so what names it comes from build arguments, empty when not given
# (never a made-up address); the labels stay valid JSON with them (no double quotes or backslashes in the values):
#   docker build --build-arg PROJECT_URL=https://github.com/YOU/selfosc-mav
#     --build-arg README_URL='https://raw.githubusercontent.com/YOU/selfosc-mav/{tag}/README.md'
#     --build-arg MAINTAINER='Your Name' --build-arg MAINTAINER_EMAIL=you@example.org -t YOU/selfosc-mav:0.1.0 .
# (one command line).
# PROJECT_URL is also the page's "webpage" in BlueOS (SELFOSC_WEBPAGE).

FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY selfosc_mav selfosc_mav
COPY sim sim
COPY params params
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /wheels .

FROM python:3.11-slim
COPY --from=build /wheels /wheels
# [plot]: matplotlib for the run's PNG (oscillation, model, verification against the model function)
RUN pip install --no-cache-dir "$(ls /wheels/selfosc_mav-*.whl)[plot]" && rm -rf /wheels \
    && useradd --create-home --uid 1000 --shell /usr/sbin/nologin selfosc \
    && mkdir -p /data && chown selfosc:selfosc /data
USER selfosc
WORKDIR /data
VOLUME ["/data"]
ARG PROJECT_URL=""
ARG README_URL=""
ARG MAINTAINER="selfosc-mav developers"
ARG MAINTAINER_EMAIL=""
ENV SELFOSC_CONNECT=udpin:127.0.0.1:14551 \
    SELFOSC_HTTP=0.0.0.0:9180 \
    SELFOSC_PROFILE=bluerov2_heavy \
    SELFOSC_WEBPAGE="${PROJECT_URL}" \
    PYTHONUNBUFFERED=1
EXPOSE 9180/tcp 14551/udp

LABEL version="0.1.0"
LABEL permissions='{\
  "ExposedPorts": {\
    "9180/tcp": {}\
  },\
  "HostConfig": {\
    "NetworkMode": "host",\
    "Binds": ["selfosc-mav-data:/data"],\
    "CpuPeriod": 100000,\
    "CpuQuota": 100000,\
    "Memory": 536870912\
  }\
}'
# double quotes, not single: Docker substitutes the build arguments only there
LABEL authors="[\
  {\
    \"name\": \"${MAINTAINER}\",\
    \"email\": \"${MAINTAINER_EMAIL}\"\
  }\
]"
LABEL company="{\
  \"about\": \"Self-oscillation identification and I-PD autotuning of heading and depth hold\",\
  \"name\": \"selfosc-mav\",\
  \"email\": \"${MAINTAINER_EMAIL}\"\
}"
LABEL type="tool"
LABEL tags='[\
  "control",\
  "tuning",\
  "navigation"\
]'
LABEL readme="${README_URL}"
LABEL links="{\
  \"website\": \"${PROJECT_URL}\"\
}"
LABEL requirements="core >= 1.1"

# --allow-remote: the pilot's laptop reaches the page over the tether; every state change needs the page's
# token (X-Selfosc-Token), so another site open in the pilot's browser cannot start, stop or restore.
CMD ["sh", "-c", "exec selfosc-mav serve --connect \"$SELFOSC_CONNECT\" --http \"$SELFOSC_HTTP\" --allow-remote --profile \"$SELFOSC_PROFILE\" --out /data/runs"]
