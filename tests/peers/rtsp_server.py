#!/usr/bin/python3
"""A local RTSP server (GStreamer's gst-rtsp-server, through Debian's python3-gi) serving a
GStreamer test pattern, for the camera conformance test of `rtsp:` sources. Usage:
rtsp_server.py PORT [WIDTHxHEIGHT] [FPS]. Prints "ready rtsp://127.0.0.1:PORT/test" when serving;
runs until killed (or 120 s)."""
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402


def main():
    port = sys.argv[1]
    w, h = (sys.argv[2] if len(sys.argv) > 2 else "320x240").split("x")
    fps = sys.argv[3] if len(sys.argv) > 3 else "15"
    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(port)
    factory = GstRtspServer.RTSPMediaFactory()
    factory.set_launch(
        f"( videotestsrc is-live=true pattern=ball ! video/x-raw,format=I420,width={w},height={h},framerate={fps}/1 "
        "! jpegenc quality=90 ! rtpjpegpay name=pay0 pt=26 )"
    )
    factory.set_shared(True)
    server.get_mount_points().add_factory("/test", factory)
    if server.attach(None) == 0:
        print("cannot bind", flush=True)
        return 1
    loop = GLib.MainLoop()
    GLib.timeout_add_seconds(120, loop.quit)
    print(f"ready rtsp://127.0.0.1:{port}/test", flush=True)
    loop.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
