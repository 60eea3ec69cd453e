//! Mutational fuzzing of every parser of outside input, on stable Rust, as ordinary tests: a
//! seed corpus from the real logs and the shipped configs, byte- and text-level mutations from
//! a seeded generator, and every input fed to the parser under `catch_unwind`. A panic fails the
//! test and leaves its input under `target/fuzz-failures/` (rerun it with
//! `VOUCH_FUZZ_REPLAY=FILE cargo test --release --test fuzz`). Deterministic: the same seed gives
//! the same inputs. `VOUCH_FUZZ_SCALE=N` scales the iterations (CI runs the default, 100; the
//! longer runs are in docs/reliability.md).
//!
//! Beyond "no panic", each target checks what must hold of what the parser accepted (finite,
//! physically possible values).

mod common;

use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use vouch_sim::rng::SplitMix64;

/// Iterations are the targets' base counts × this (default 100: about half a minute here).
fn scale() -> usize {
    std::env::var("VOUCH_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100)
}

/// Byte and text mutations of corpus entries.
struct Mutator {
    rng: SplitMix64,
    corpus: Vec<Vec<u8>>,
}

const INTERESTING: [&[u8]; 16] = [
    b"0",
    b"-1",
    b"1e300",
    b"-1e300",
    b"nan",
    b"inf",
    b"-inf",
    b"1e-300",
    b"4294967295",
    b"18446744073709551615",
    b"\"\"",
    b"[]",
    b"{",
    b"\x00",
    b"\xff\xff\xff\xff",
    b"\xfd",
];

impl Mutator {
    fn new(seed: u64, corpus: Vec<Vec<u8>>) -> Self {
        assert!(!corpus.is_empty(), "empty corpus");
        Self {
            rng: SplitMix64::new(seed),
            corpus,
        }
    }

    fn below(&mut self, n: usize) -> usize {
        (self.rng.next_u64() % n.max(1) as u64) as usize
    }

    fn next(&mut self) -> Vec<u8> {
        let pick = self.below(self.corpus.len());
        let mut v = self.corpus[pick].clone();
        let ops = 1 + self.below(6);
        for _ in 0..ops {
            let len = v.len().max(1);
            match self.below(9) {
                0 => {
                    let i = self.below(len);
                    if let Some(b) = v.get_mut(i) {
                        *b ^= 1 << self.below(8);
                    }
                }
                1 => {
                    let i = self.below(len);
                    if let Some(b) = v.get_mut(i) {
                        *b = self.rng.next_u64() as u8;
                    }
                }
                2 => {
                    let i = self.below(len + 1).min(v.len());
                    let n = 1 + self.below(16);
                    let bytes: Vec<u8> = (0..n).map(|_| self.rng.next_u64() as u8).collect();
                    v.splice(i..i, bytes);
                }
                3 => {
                    let i = self.below(len).min(v.len());
                    let n = (1 + self.below(64)).min(v.len() - i);
                    v.drain(i..i + n);
                }
                4 => {
                    let cut = self.below(len + 1).min(v.len());
                    v.truncate(cut);
                }
                5 => {
                    // a run of the input repeated
                    let i = self.below(len).min(v.len());
                    let n = (1 + self.below(128)).min(v.len() - i);
                    let run = v[i..i + n].to_vec();
                    let at = self.below(v.len() + 1).min(v.len());
                    v.splice(at..at, run);
                }
                6 => {
                    // a number or token where a number stood (text formats)
                    let tok = INTERESTING[self.below(INTERESTING.len())];
                    match v.iter().position(|b| b.is_ascii_digit()) {
                        Some(p0) if self.below(2) == 0 => {
                            let start = p0 + self.below(v.len() - p0).min(8);
                            let start = start.min(v.len());
                            let end = (start..v.len())
                                .find(|&k| !(v[k].is_ascii_digit() || v[k] == b'.'))
                                .unwrap_or(v.len());
                            v.splice(start..end, tok.iter().copied());
                        }
                        _ => {
                            let at = self.below(v.len() + 1).min(v.len());
                            v.splice(at..at, tok.iter().copied());
                        }
                    }
                }
                7 => {
                    // splice in a piece of another corpus entry
                    let pick = self.below(self.corpus.len());
                    let o = self.corpus[pick].clone();
                    if !o.is_empty() {
                        let i = self.below(o.len());
                        let n = (1 + self.below(256)).min(o.len() - i);
                        let at = self.below(v.len() + 1).min(v.len());
                        v.splice(at..at, o[i..i + n].iter().copied());
                    }
                }
                _ => {
                    // an interesting byte value
                    let i = self.below(len);
                    let b = [0u8, 0xFF, 0x7F, 0x80, 0xFD, 0xFE, b'\n', b'"'][self.below(8)];
                    if let Some(x) = v.get_mut(i) {
                        *x = b;
                    }
                }
            }
        }
        v
    }
}

fn failures_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-failures");
    std::fs::create_dir_all(&d).expect("target/fuzz-failures");
    d
}

/// Feeds `iters` mutations of `corpus` to `f`, each under `catch_unwind`; fails listing the
/// inputs that panicked (saved for replay).
fn fuzz(name: &str, seed: u64, corpus: Vec<Vec<u8>>, iters: usize, f: impl Fn(&[u8])) {
    if let Ok(p) = std::env::var("VOUCH_FUZZ_REPLAY") {
        if p.contains(name) {
            let input = std::fs::read(&p).expect("replay input");
            f(&input);
            return;
        }
    }
    // the seeds themselves first
    for s in &corpus {
        f(s);
    }
    let mut m = Mutator::new(seed, corpus);
    let mut failed = Vec::new();
    // with VOUCH_FUZZ_TRACE set each input is written before it runs: after a hang, the file
    // holds the input that hung
    let trace = std::env::var("VOUCH_FUZZ_TRACE")
        .is_ok()
        .then(|| failures_dir().join(format!("{name}-current.bin")));
    for i in 0..iters * scale() {
        let input = m.next();
        if let Some(t) = &trace {
            let _ = std::fs::write(t, &input);
            if i % 500 == 0 {
                eprintln!("{name}: {i} inputs");
            }
        }
        if catch_unwind(AssertUnwindSafe(|| f(&input))).is_err() {
            let p = failures_dir().join(format!("{name}-{i}.bin"));
            if let Ok(mut fh) = std::fs::File::create(&p) {
                let _ = fh.write_all(&input);
            }
            failed.push(p);
            if failed.len() >= 5 {
                break;
            }
        }
    }
    assert!(
        failed.is_empty(),
        "{name}: {} inputs panicked, saved as {:?} (replay with VOUCH_FUZZ_REPLAY=FILE)",
        failed.len(),
        failed
    );
}

fn tlog_bytes() -> Vec<u8> {
    std::fs::read(common::shared_data("tlogs/ardusub_small.tlog")).expect("tlog")
}

/// The real ArduSub log cut into pieces of a few hundred records (a corpus of real frames).
fn tlog_pieces(n: usize, piece: usize) -> Vec<Vec<u8>> {
    let b = tlog_bytes();
    (0..n)
        .map(|k| {
            let start = (b.len() / n) * k;
            b[start..(start + piece).min(b.len())].to_vec()
        })
        .collect()
}

#[test]
fn fuzz_mavlink_bytes_through_the_bridge() {
    use vouch::mavlink::Bridge;
    // MAVLink frames without the tlog stamps: the live link's bytes
    let (recs, _) = vouch_hal::mavio::read_tlog(&tlog_bytes()[..200_000]);
    let mut stream = Vec::new();
    for r in recs.iter().take(2000) {
        let mut e =
            vouch_hal::mavio::MavEncoder::new(r.header.system_id as u8, r.header.component_id);
        e.encode(&r.message, &mut stream).expect("encode");
    }
    let corpus: Vec<Vec<u8>> = stream.chunks(3000).map(<[u8]>::to_vec).collect();
    fuzz("mavlink", 1, corpus, 3000, |bytes| {
        let mut sink = Vec::new();
        let mut br = Bridge::new(bytes, &mut sink);
        for k in 0..4u64 {
            br.receive(1_000_000 + k * 10_000);
            br.poll_out(1_000_000 + k * 10_000);
        }
        // whatever it accepted is physically possible
        for t in [1_000_000u64, 1_020_000, 1_040_000] {
            if let Ok(a) = br.attitude_at(t) {
                assert!(vouch::mavlink::bridge::attitude_ok(&a), "{a:?}");
            }
            if let Ok(h) = br.height_at(t) {
                assert!(h.is_finite() && (0.0..=500.0).contains(&h), "height {h}");
            }
        }
    });
}

#[test]
fn fuzz_tlog_reader() {
    fuzz("tlog", 2, tlog_pieces(12, 4000), 2500, |bytes| {
        let mut r = vouch_hal::mavio::TlogReader::new(bytes);
        let n = r.by_ref().count() as u64;
        assert_eq!(n, r.stats.records);
        assert!(n <= bytes.len() as u64 / 9 + 1);
    });
}

#[test]
fn fuzz_dronecan_range_frames() {
    use vouch_hal::can::{encode_frames, RangeDecoder, RangeMeasurement};
    let m = RangeMeasurement {
        sensor_time_us: 0,
        received_us: 0,
        source_node: 42,
        sensor_id: 3,
        field_of_view_rad: 0.05,
        sensor_type: 2,
        reading_type: 1,
        range_m: 12.5,
    };
    // a byte form of a frame sequence: [id (4 bytes LE), len, data…] per frame
    let mut seed = Vec::new();
    for t in 0..4u8 {
        for (id, data) in encode_frames(&m, 16, t) {
            seed.extend(id.to_le_bytes());
            seed.push(data.len() as u8);
            seed.extend(&data);
        }
    }
    fuzz("dronecan", 3, vec![seed], 20_000, |bytes| {
        let mut d = RangeDecoder::default();
        let mut i = 0;
        while i + 5 <= bytes.len() {
            let id = u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
            let n = usize::from(bytes[i + 4]).min(8).min(bytes.len() - i - 5);
            let data = &bytes[i + 5..i + 5 + n];
            i += 5 + n;
            let Some(id) = embedded_can::ExtendedId::new(id & 0x1FFF_FFFF) else {
                continue;
            };
            let Some(frame) = <CanFrame as embedded_can::Frame>::new(id, data) else {
                continue;
            };
            if let Some(r) = d.push(&frame, 1) {
                if r.is_valid() {
                    assert!(r.range_m > 0.0 && r.range_m <= vouch_hal::can::MAX_PLAUSIBLE_RANGE_M);
                    assert!((0.0..=std::f32::consts::PI).contains(&r.field_of_view_rad));
                }
            }
        }
    });
}

/// A minimal CAN frame for the decoder (it takes any `embedded_can::Frame`).
struct CanFrame(u32, heapless::Vec<u8, 8>);

impl embedded_can::Frame for CanFrame {
    fn new(id: impl Into<embedded_can::Id>, data: &[u8]) -> Option<Self> {
        let embedded_can::Id::Extended(e) = id.into() else {
            return None;
        };
        heapless::Vec::from_slice(data)
            .ok()
            .map(|d| CanFrame(e.as_raw(), d))
    }
    fn new_remote(_: impl Into<embedded_can::Id>, _: usize) -> Option<Self> {
        None
    }
    fn is_extended(&self) -> bool {
        true
    }
    fn is_remote_frame(&self) -> bool {
        false
    }
    fn id(&self) -> embedded_can::Id {
        embedded_can::Id::Extended(embedded_can::ExtendedId::new(self.0).expect("29-bit id"))
    }
    fn dlc(&self) -> usize {
        self.1.len()
    }
    fn data(&self) -> &[u8] {
        &self.1
    }
}

fn shipped_configs() -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut out = Vec::new();
    for sub in ["", "cameras", "companion"] {
        for e in std::fs::read_dir(dir.join(sub)).expect("configs") {
            let p = e.expect("entry").path();
            if p.extension().is_some_and(|x| x == "toml") {
                out.push(std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

#[test]
fn fuzz_config() {
    fuzz("config", 4, shipped_configs(), 4000, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        if let Ok(c) = vouch::config::Config::parse(&text, Path::new("fuzz.toml")) {
            // what validates is usable: numbers finite, a camera geometry or a clear error
            let u = c.uncertainty_model();
            assert!(u.coverage_k.is_finite() && u.sigmas.u_focal_rel.is_finite());
            if let Ok(ec) = c.camera_geometry(640, 480) {
                assert!(ec.intrinsics.focal_px.is_finite() && ec.intrinsics.focal_px >= 1.0);
                assert!(ec.mount.r_cam_to_body.iter().all(|v| v.is_finite()));
            }
        }
    });
}

#[test]
fn fuzz_missions() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/missions");
    let mut corpus: Vec<Vec<u8>> = std::fs::read_dir(dir)
        .expect("missions")
        .map(|e| std::fs::read(e.expect("entry").path()).expect("read"))
        .collect();
    corpus.push(
        br#"{"fileType":"Plan","mission":{"cruiseSpeed":4,"plannedHomePosition":[30.0,-98.0,200],
          "items":[{"command":22,"params":[0,0,0,null,30.0,-98.0,50]},
                   {"command":16,"params":[0,0,0,null,30.0005,-98.0,50]},
                   {"command":178,"params":[1,6,-1,0,0,0,0]},
                   {"command":21,"params":[0,0,0,null,30.0005,-97.9995,0]}]}}"#
            .to_vec(),
    );
    fuzz("mission", 5, corpus, 4000, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        let m = toml::from_str::<vouch_sim::Mission>(&text)
            .ok()
            .filter(|m| m.validate().is_ok())
            .or_else(|| vouch_sim::Mission::from_qgc_plan(&text).ok());
        if let Some(m) = m {
            let t = m.duration_s();
            assert!(
                t.is_finite() && t <= vouch_sim::mission::MAX_DURATION_S,
                "{t}"
            );
        }
    });
}

#[test]
fn fuzz_ground_truth_csv() {
    let gt = std::fs::read(common::shared_data("subvo-part1/gt1.csv")).expect("gt");
    fuzz("gt", 6, vec![gt], 10_000, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        let fmt = vouch::eval::dataset::GtFormat::default();
        if let Ok(rows) = vouch::eval::dataset::parse_gt(&text, &fmt, Path::new("gt.csv")) {
            assert!(rows
                .iter()
                .flatten()
                .all(|v| v.is_finite() && v.abs() <= vouch::eval::dataset::MAX_GT_M));
        }
    });
}

#[test]
fn fuzz_calibration_yaml() {
    let cal =
        std::fs::read(common::shared_data("subvo-part1/camera_calibration.yaml")).expect("cal");
    let dir = std::env::temp_dir().join(format!("vouch-fuzz-cal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("c.yaml");
    fuzz("calibration", 7, vec![cal], 1500, |bytes| {
        std::fs::write(&path, bytes).expect("write");
        if let Ok(c) = vouch::eval::dataset::Calibration::load(&path) {
            assert!(c.k.iter().flatten().all(|v| v.is_finite()));
            assert!(c.dist.len() <= 14 && c.dist.iter().all(|v| v.is_finite()));
        }
    });
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fuzz_calibration_formats() {
    // one file of each format vouch reads as a camera's calibration (OpenCV, ROS, Kalibr)
    let opencv = "%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1000., 0., 640., 0., 1000., 360., 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.1, 0.02, 0., 0., 0. ]\n";
    let ros = "image_width: 752\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [461.6, 0, 362.7, 0, 460.2, 246.0, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.277, 0.067, 0.0009, 0.0001, 0]\n";
    let kalibr = "cam0:\n  camera_model: pinhole\n  intrinsics: [458.654, 457.296, 367.215, 248.375]\n  distortion_model: radtan\n  distortion_coeffs: [-0.2834, 0.0739, 0.0002, 0.00002]\n  resolution: [752, 480]\n";
    let corpus = [opencv, ros, kalibr]
        .iter()
        .map(|s| s.as_bytes().to_vec())
        .collect();
    let opts = vouch::calib::ReadOptions::default();
    fuzz("calib", 11, corpus, 3000, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        if let Ok(c) = vouch::calib::parse(&text, Path::new("c.yaml"), &opts) {
            // what is read is finite, plausible and in OpenCV's model
            assert!([c.fx, c.fy, c.cx, c.cy]
                .iter()
                .all(|v| v.is_finite() && *v >= 0.0));
            assert!(c.distortion.len() <= 14 && c.distortion.iter().all(|v| v.is_finite()));
            assert!(c.size.0 >= 1 && c.size.1 >= 1);
            assert!(
                vouch::calib::plausibility(&c.k(), &c.distortion, c.size.0, c.size.1).is_empty()
            );
        }
    });
}

#[test]
fn fuzz_image_files() {
    use opencv::core::{Mat, Vector};
    let tex = vouch_sim::GroundTexture::procedural(2, 256, 0.05).expect("texture");
    let scene = common::Scene::new(&tex, 96, 64, 80.0);
    let img: Mat = scene.render(
        nalgebra::Vector3::new(0.0, 0.0, -5.0),
        vouch::core::Attitude::default(),
    );
    let mut corpus = Vec::new();
    for ext in [".png", ".jpg"] {
        let mut out = Vector::<u8>::new();
        opencv::imgcodecs::imencode(ext, &img, &mut out, &Vector::new()).expect("encode");
        corpus.push(out.iter().collect::<Vec<u8>>());
    }
    fuzz("image", 8, corpus, 600, |bytes| {
        if let Ok(m) = vouch_hal::image::decode(bytes, opencv::imgcodecs::IMREAD_GRAYSCALE, "x") {
            use opencv::prelude::MatTraitConst;
            assert!((m.cols() as u64) * (m.rows() as u64) <= vouch_hal::image::MAX_IMAGE_PIXELS);
        }
    });
}

#[test]
fn fuzz_photo_metadata() {
    // the real photo's header (EXIF with GPS and a thumbnail, XMP) up to its image data, and
    // the same with a DJI-style XMP packet
    let real =
        std::fs::read(common::shared_data("textures/caliterra_IMG_9400.jpg")).expect("photo");
    let head = real[..real.len().min(64 * 1024)].to_vec();
    let mut xmp = b"http://ns.adobe.com/xap/1.0/\0".to_vec();
    xmp.extend_from_slice(br#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" drone-dji:RelativeAltitude="+50.2" drone-dji:FlightYawDegree="12"/></rdf:RDF></x:xmpmeta>"#);
    let mut dji = head[..2].to_vec();
    dji.extend_from_slice(&[0xFF, 0xE1]);
    dji.extend_from_slice(&u16::try_from(xmp.len() + 2).expect("len").to_be_bytes());
    dji.extend_from_slice(&xmp);
    dji.extend_from_slice(&head[2..]);
    let seed = vouch::eval::photos::parse_meta(&dji).expect("seed");
    assert_eq!(seed.relative_alt_m, Some(50.2));
    assert!(seed.lat_deg.is_some() && seed.focal_px.is_some());
    fuzz("photo_metadata", 9, vec![head, dji], 1500, |bytes| {
        if let Ok(m) = vouch::eval::photos::parse_meta(bytes) {
            for v in [
                m.lat_deg,
                m.lon_deg,
                m.gps_alt_m,
                m.relative_alt_m,
                m.focal_px,
                m.flight_yaw_deg,
            ]
            .into_iter()
            .flatten()
            {
                assert!(v.is_finite());
            }
        }
    });
}
