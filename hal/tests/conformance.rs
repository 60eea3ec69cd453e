//! HAL conformance: the suite of `vouch_hal::conformance`, run against every back end that can
//! run here — serial over a pty pair, UDP and TCP loopback, tlog replay, image folder, video
//! file — plus link reconnection, busy/missing devices, and the DroneCAN decoder on a live
//! vcan interface where one can be created.

use opencv::core::{Mat, Scalar, CV_8UC3};
use opencv::prelude::*;
use std::io::{Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use vouch_hal::camera::{CameraSpec, ImageFolder, VideoFile};
use vouch_hal::conformance;
use vouch_hal::link::{LinkSpec, ReconnectingLink, TcpLink, TlogLink, UdpClient, UdpServer};
use vouch_hal::mavio::{MavDecoder, MavEncoder};
use vouch_hal::ErrorKind;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-hal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn textured(i: i32) -> Mat {
    let mut m = Mat::new_rows_cols_with_default(120, 160, CV_8UC3, Scalar::all(0.0)).unwrap();
    for y in 0..120 {
        for x in 0..160 {
            let v = ((x * 7 + y * 13 + i * 5) % 251) as u8;
            *m.at_2d_mut::<opencv::core::Vec3b>(y, x).unwrap() = [v, v / 2, 255 - v].into();
        }
    }
    m
}

#[test]
fn serial_over_a_pty_pair() {
    let (a, b) = serialport::TTYPort::pair().expect("pty pair");
    let (mut a, mut b) = (a, b);
    for p in [&mut a, &mut b] {
        serialport::SerialPort::set_timeout(p, Duration::ZERO).unwrap();
    }
    // and the path the runtime uses: open the slave by name through the link string
    let name = serialport::SerialPort::name(&b).expect("pty name");
    drop(b);
    let b = LinkSpec::parse(&format!("serial:{name}:115200"))
        .unwrap()
        .open()
        .unwrap();
    conformance::byte_link(Box::new(a), b, true).unwrap();
}

#[test]
fn udp_loopback() {
    let server = UdpServer::bind(([127, 0, 0, 1], 0).into()).unwrap();
    let addr = server.local_addr().unwrap();
    let client = UdpClient::connect(addr).unwrap();
    // the client speaks first (udpin answers the last sender)
    conformance::byte_link(Box::new(client), Box::new(server), false).unwrap();
}

#[test]
fn tcp_loopback() {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let client = TcpLink::connect(addr).unwrap();
    let (s, _) = l.accept().unwrap();
    s.set_nonblocking(true).unwrap();
    conformance::byte_link(Box::new(client), Box::new(s), true).unwrap();
}

#[test]
fn busy_and_missing_are_named() {
    let held = UdpServer::bind(([127, 0, 0, 1], 0).into()).unwrap();
    let addr = held.local_addr().unwrap();
    let e = LinkSpec::parse(&format!("udpin:{addr}"))
        .unwrap()
        .open()
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::Busy, "{e}");
    assert!(e.to_string().contains(&addr.to_string()), "{e}");
    let e = LinkSpec::parse("tcpout:127.0.0.1:1")
        .unwrap()
        .open()
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    let e = vouch_hal::camera::open(&CameraSpec::parse("v4l2:/dev/video-none").unwrap())
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::NotFound, "{e}");
    assert!(e.to_string().contains("/dev/video-none"));
    let e = vouch_hal::camera::open(&CameraSpec::parse("images:/no/such/dir").unwrap())
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::NotFound, "{e}");
    let e = vouch_hal::camera::open(&CameraSpec::parse("video:/no/such.mp4").unwrap())
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::NotFound, "{e}");
}

#[test]
fn tcp_link_reconnects_after_the_peer_goes_away() {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let link = ReconnectingLink::open(LinkSpec::TcpOut(addr)).unwrap();
    let (s1, _) = l.accept().unwrap();
    drop(s1); // the autopilot side goes away
              // reads notice the close and reconnect with backoff; meanwhile writes are counted, not lost
              // silently
    let mut r = link.clone();
    let mut w = link.clone();
    l.set_nonblocking(true).unwrap();
    let t0 = Instant::now();
    let mut s2 = None;
    let mut buf = [0u8; 16];
    while s2.is_none() && t0.elapsed() < Duration::from_secs(10) {
        let _ = r.read(&mut buf);
        let _ = w.write(&[1, 2, 3]);
        if let Ok((s, _)) = l.accept() {
            s2 = Some(s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut s2 = s2.expect("the link reconnected");
    let st = link.stats();
    assert!(st.reconnects >= 1, "{st:?}");
    assert!(st.dropped_tx_bytes > 0 || st.connected, "{st:?}");
    // and data flows on the new connection
    let t1 = Instant::now();
    while !link.stats().connected && t1.elapsed() < Duration::from_secs(5) {
        let _ = r.read(&mut buf);
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut enc = MavEncoder::new(1, 1);
    s2.set_nonblocking(true).unwrap();
    enc.encode(
        &mavlink::dialects::ardupilotmega::MavMessage::HEARTBEAT(Default::default()),
        &mut s2,
    )
    .unwrap();
    let mut dec = MavDecoder::new(r);
    let t2 = Instant::now();
    let mut got = None;
    while got.is_none() && t2.elapsed() < Duration::from_secs(5) {
        got = dec.poll();
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(got.is_some(), "no message after reconnect");
}

fn tlog_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/tlogs/ardusub_small.tlog")
}

#[test]
fn tlog_link_replays_the_real_log() {
    let mut t = TlogLink::open(&tlog_path(), true).unwrap();
    let _ = t.write(&[1, 2, 3]).unwrap();
    assert_eq!(t.written_bytes, 3);
    let mut dec = MavDecoder::new(t);
    let mut n = 0;
    while dec.poll().is_some() {
        n += 1;
    }
    assert!(n > 35_000, "{n} messages");
    // the log's own bad frames are counted by the reader, and the replay re-frames only good ones
    assert_eq!(dec.bad_frames, 0);
    assert!(dec.get_mut().bad_frames > 0);
    let e = TlogLink::open(Path::new("/no/such.tlog"), true)
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::NotFound);
}

#[test]
fn image_folder_source() {
    let d = tmp("images");
    for i in 0..6 {
        opencv::imgcodecs::imwrite_def(
            d.join(format!("f{i:03}.png")).to_str().unwrap(),
            &textured(i),
        )
        .unwrap();
    }
    // a corrupt file in the middle and one of another size: skipped with InvalidData
    std::fs::write(d.join("f002b.png"), b"not a png").unwrap();
    let small = Mat::new_rows_cols_with_default(10, 10, CV_8UC3, Scalar::all(9.0)).unwrap();
    opencv::imgcodecs::imwrite_def(d.join("f004b.png").to_str().unwrap(), &small).unwrap();
    std::fs::write(d.join("notes.txt"), b"ignored").unwrap();
    let mut src = ImageFolder::open(&d, 200.0).unwrap();
    assert_eq!(vouch_hal::camera::FrameSource::size(&src), (160, 120));
    let n = conformance::frame_source(&mut src, 100).unwrap();
    assert_eq!(n, 6);
}

#[test]
fn video_file_source() {
    let d = tmp("video");
    let p = d.join("clip.avi");
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w = opencv::videoio::VideoWriter::new(
        p.to_str().unwrap(),
        fourcc,
        25.0,
        opencv::core::Size::new(160, 120),
        true,
    )
    .unwrap();
    assert!(w.is_opened().unwrap(), "OpenCV here cannot write MJPG AVI");
    for i in 0..8 {
        w.write(&textured(i)).unwrap();
    }
    drop(w);
    let mut src = VideoFile::open(&p, Some(500.0)).unwrap();
    assert_eq!(vouch_hal::camera::FrameSource::size(&src), (160, 120));
    let n = conformance::frame_source(&mut src, 100).unwrap();
    assert_eq!(n, 8);
    // a file that is not a video
    std::fs::write(d.join("bad.avi"), b"garbage").unwrap();
    let e = VideoFile::open(&d.join("bad.avi"), None).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::Unsupported, "{e}");
}

#[test]
fn dronecan_range_on_a_live_vcan_interface() {
    use vouch_hal::can::{encode_frames, RangeMeasurement, RangeSource, SocketCanRange};
    let ifname = "vcanvouch";
    let made = std::process::Command::new("ip")
        .args(["link", "add", "dev", ifname, "type", "vcan"])
        .status()
        .is_ok_and(|s| s.success())
        && std::process::Command::new("ip")
            .args(["link", "set", "up", ifname])
            .status()
            .is_ok_and(|s| s.success());
    if !made && !Path::new(&format!("/sys/class/net/{ifname}")).exists() {
        eprintln!("SKIPPED: cannot create a vcan interface here (needs root and the vcan kernel module); the decoder is unit-tested with frames");
        return;
    }
    let mut rx = SocketCanRange::open(ifname).unwrap();
    let tx = SocketCanRange::open(ifname).unwrap();
    let m = RangeMeasurement {
        sensor_time_us: 5,
        received_us: 0,
        source_node: 9,
        sensor_id: 1,
        field_of_view_rad: 0.1,
        sensor_type: 2,
        reading_type: 1,
        range_m: 23.5,
    };
    for (id, data) in encode_frames(&m, 16, 3) {
        tx.send(id, &data).unwrap();
    }
    let t0 = Instant::now();
    let mut got = None;
    while got.is_none() && t0.elapsed() < Duration::from_secs(2) {
        got = rx.poll().unwrap();
    }
    let _ = std::process::Command::new("ip")
        .args(["link", "del", ifname])
        .status();
    assert_eq!(got.map(|g| g.range_m), Some(23.5));
}

/// Whether CI asked for every test peer (`.ci/run` sets VOUCH_REQUIRE_PEERS=1): then a missing
/// peer fails the test instead of skipping it.
fn peers_required() -> bool {
    std::env::var("VOUCH_REQUIRE_PEERS").is_ok_and(|v| v == "1")
}

fn gst_has(element: &str) -> bool {
    std::process::Command::new("gst-inspect-1.0")
        .arg(element)
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn gstreamer_pipeline_source() {
    if !gst_has("videotestsrc") {
        assert!(
            !peers_required(),
            "GStreamer's videotestsrc is missing (gstreamer1.0-plugins-base)"
        );
        eprintln!("skipped: no GStreamer videotestsrc (apt-get install gstreamer1.0-plugins-base gstreamer1.0-tools)");
        return;
    }
    let spec = CameraSpec::parse(
        "gst:videotestsrc num-buffers=25 pattern=ball ! video/x-raw,width=320,height=240,framerate=30/1",
    )
    .unwrap();
    let mut cam = vouch_hal::camera::open(&spec).expect("gst source opens");
    assert_eq!(cam.size(), (320, 240));
    let n = conformance::frame_source(cam.as_mut(), 100).unwrap();
    assert!((20..=25).contains(&n), "{n} of 25 frames before the end");
    // a pipeline GStreamer cannot build is an error naming it, not a panic
    let bad = CameraSpec::parse("gst:nosuchelement ! appsink").unwrap();
    let e = vouch_hal::camera::open(&bad)
        .err()
        .expect("no such element");
    assert!(e.to_string().contains("nosuchelement"), "{e}");
}

#[test]
fn rtsp_source_from_a_local_rtsp_server() {
    let server = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/peers/rtsp_server.py");
    let have = std::process::Command::new("/usr/bin/python3")
        .args(["-c", "import gi; gi.require_version('GstRtspServer', '1.0'); from gi.repository import GstRtspServer"])
        .output()
        .is_ok_and(|o| o.status.success())
        && gst_has("rtpjpegpay");
    if !have {
        assert!(!peers_required(), "the RTSP server peer is missing (python3-gi, gir1.2-gst-rtsp-server-1.0, gstreamer1.0-plugins-good)");
        eprintln!("skipped: no GStreamer RTSP server (apt-get install python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-good)");
        return;
    }
    // a free port: bind, read it, release
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = std::process::Command::new("/usr/bin/python3")
        .arg(&server)
        .arg(port.to_string())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("rtsp server");
    let mut line = String::new();
    {
        use std::io::BufRead;
        let out = child.stdout.take().unwrap();
        std::io::BufReader::new(out).read_line(&mut line).unwrap();
    }
    assert!(line.starts_with("ready"), "server: {line}");
    let url = format!("rtsp://127.0.0.1:{port}/test");
    let spec = CameraSpec::parse(&url).unwrap();
    assert_eq!(spec, CameraSpec::parse(&format!("rtsp:{url}")).unwrap());
    let r = vouch_hal::camera::open(&spec);
    let mut cam = match r {
        Ok(c) => c,
        Err(e) => {
            let _ = child.kill();
            panic!("rtsp source: {e}");
        }
    };
    assert_eq!(cam.size(), (320, 240));
    let n = conformance::frame_source(cam.as_mut(), 20);
    // the server going away is a lost connection (the camera role reopens), not an end
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(n, Ok(20));
    let mut buf = vec![std::mem::MaybeUninit::uninit(); 320 * 240];
    let mut kinds = Vec::new();
    for _ in 0..200 {
        match cam.next_into(&mut buf) {
            Ok(_) => continue,
            Err(e) => {
                kinds.push(e.kind());
                break;
            }
        }
    }
    assert_eq!(kinds, [ErrorKind::Disconnected], "after the server stopped");
    // nobody serving: a clear error within the open timeout
    let t = Instant::now();
    let e = vouch_hal::camera::open(&spec)
        .err()
        .expect("nothing serves");
    assert!(t.elapsed() < Duration::from_secs(15), "{:?}", t.elapsed());
    assert!(e.to_string().contains(&url), "{e}");
}
