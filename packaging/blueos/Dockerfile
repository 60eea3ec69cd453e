# vouch as a BlueOS extension (arm64 for a Raspberry Pi 4/5 or Jetson, amd64), built from the
# repository root:
#   docker buildx build --platform linux/arm64,linux/amd64 -f packaging/blueos/Dockerfile \
#       -t YOURNAME/blueos-vouch:0.1.0 --push .
# then in BlueOS: Extensions > Installed > "+", image YOURNAME/blueos-vouch, tag 0.1.0 (the
# permissions below are filled in from the label). Configuration: configs/companion/blueos.toml,
# replaced by mounting your own at /etc/vouch/companion/blueos.toml (the Binds below map
# /usr/blueos/extensions/vouch on the vehicle to /var/lib/vouch: summaries, flight logs).
#
# OpenCV 4.6 comes from Debian bookworm on both architectures (no OpenCV build).

FROM rust:1-bookworm AS build
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libopencv-dev clang libclang-dev pkg-config \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin vouch

FROM debian:bookworm-slim
# the OpenCV libraries vouch links (ldd target/release/vouch), GStreamer for rtsp:/gst: cameras
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 libopencv-features2d406 \
      libopencv-calib3d406 libopencv-video406 libopencv-videoio406 libopencv-dnn406 \
      libopencv-flann406 gstreamer1.0-plugins-base gstreamer1.0-plugins-good \
      gstreamer1.0-libav ca-certificates \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/vouch /usr/bin/vouch
COPY configs /etc/vouch
ENV VOUCH_LOG=info
# the live view (vouch run --http); BlueOS lists it through /register_service
EXPOSE 8088/tcp

LABEL version="0.1.0"
# host network (MAVLink over UDP to BlueOS's router, the RTSP camera, the live page), the host's
# IPC namespace and /dev/shm (iceoryx2's shared memory: `vouch monitor` on the host sees the run),
# /dev for serial or V4L2 devices
LABEL permissions='\
{\
  "NetworkMode": "host",\
  "HostConfig": {\
    "NetworkMode": "host",\
    "IpcMode": "host",\
    "Privileged": true,\
    "Binds": [\
      "/dev:/dev",\
      "/dev/shm:/dev/shm",\
      "/usr/blueos/extensions/vouch:/var/lib/vouch"\
    ]\
  }\
}'
LABEL authors='[{"name": "vouch", "email": ""}]'
LABEL company='{"about": "Monocular visual odometry with an honest covariance", "name": "vouch", "email": ""}'
LABEL type="device-integration"
LABEL tags='["navigation", "positioning"]'
# where the extension's page and source are: docker buildx build --build-arg OWNER=… --build-arg REPO=…
ARG OWNER=OWNER
ARG REPO=vouch
LABEL readme="https://raw.githubusercontent.com/${OWNER}/${REPO}/{tag}/README.md"
LABEL links="{\"source\": \"https://github.com/${OWNER}/${REPO}\"}"
LABEL requirements="core >= 1.1"

WORKDIR /etc/vouch
ENTRYPOINT ["/usr/bin/vouch", "run", "--config", "/etc/vouch/companion/blueos.toml", \
            "--http", "0.0.0.0:8088", "--out", "/var/lib/vouch"]
