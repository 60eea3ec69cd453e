//! A folder of survey photos read through EXIF and XMP, on the real Caliterra JPEG (Canon
//! SX260 HS, EXIF GPS and focal-plane resolution, no drone XMP) and on copies of it carrying a
//! DJI-style XMP packet.

mod common;

use common::shared_data;
use std::path::{Path, PathBuf};
use std::process::Command;
use vouch::eval::photos::{read_meta, read_photo_folder};
use vouch::eval::survey::read_dataset;

/// A fresh folder for one test.
fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-photos-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp");
    d
}

fn photo() -> Vec<u8> {
    std::fs::read(shared_data("textures/caliterra_IMG_9400.jpg")).expect("photo")
}

/// The photo with an XMP APP1 segment carrying `attrs` (drone-dji attributes) right after SOI.
fn with_dji_xmp(attrs: &str) -> Vec<u8> {
    let b = photo();
    let xmp = format!(
        r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description rdf:about="" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" {attrs}/></rdf:RDF></x:xmpmeta>"#
    );
    let mut body = b"http://ns.adobe.com/xap/1.0/\0".to_vec();
    body.extend_from_slice(xmp.as_bytes());
    let len = u16::try_from(body.len() + 2).expect("segment length");
    let mut out = b[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(&body);
    out.extend_from_slice(&b[2..]);
    out
}

#[test]
fn exif_of_a_real_photo() {
    let m = read_meta(&shared_data("textures/caliterra_IMG_9400.jpg")).expect("meta");
    // GPS 30° 10′ 15.858″ N, 98° 5′ 22.962″ W, 410.6 m (as exiftool and PIL read it)
    let lat = 30.0 + 10.0 / 60.0 + 15.858 / 3600.0;
    let lon = -(98.0 + 5.0 / 60.0 + 22.962 / 3600.0);
    assert!((m.lat_deg.expect("lat") - lat).abs() < 1e-9);
    assert!((m.lon_deg.expect("lon") - lon).abs() < 1e-9);
    assert!((m.gps_alt_m.expect("alt") - 410.6).abs() < 1e-9);
    assert_eq!((m.width_px, m.height_px), (Some(4000), Some(3000)));
    // 4.5 mm at 16 393.44 px per inch of the focal plane: 2904.3 px
    let f = m.focal_px.expect("focal");
    assert!((f - 4.5 * 16_393.442_622_950_82 / 25.4).abs() < 0.01, "{f}");
    // a Canon compact writes no drone XMP
    assert_eq!(m.relative_alt_m, None);
    assert_eq!(m.flight_yaw_deg, None);
}

#[test]
fn a_folder_of_photos_becomes_the_rows_of_frames_csv() {
    let dir = tmp("dji");
    for (i, yaw) in ["+12.5", "+13.0"].iter().enumerate() {
        let b = with_dji_xmp(&format!(
            r#"drone-dji:RelativeAltitude="+60.30" drone-dji:GimbalPitchDegree="-89.9" drone-dji:GimbalYawDegree="{yaw}" drone-dji:FlightYawDegree="{yaw}" drone-dji:FlightRollDegree="1.2" drone-dji:FlightPitchDegree="-3.4""#
        ));
        std::fs::write(dir.join(format!("DJI_{i:04}.JPG")), b).expect("write");
    }
    std::fs::write(dir.join("notes.txt"), "not a photo").expect("write");
    let set = read_dataset(&dir, None).expect("dataset");
    assert_eq!(set.images, dir);
    let f = &set.frames;
    assert_eq!(f.len(), 2);
    assert_eq!(f[0].file, "DJI_0000.JPG");
    assert_eq!(f[0].rel_alt_m, 60.3);
    assert_eq!(f[1].flight_yaw_deg, Some(13.0));
    assert_eq!(f[0].gimbal_pitch_deg, Some(-89.9));
    assert_eq!(f[0].flight_roll_deg, Some(1.2));
    assert_eq!(f[0].flight_pitch_deg, Some(-3.4));
    assert!((f[0].focal_px - 2904.3).abs() < 0.1);
    assert_eq!((f[0].width_px, f[0].height_px), (4000, 3000));
}

#[test]
fn what_a_photo_lacks_is_named() {
    let dir = tmp("lacking");
    let real = photo();
    for i in 0..2 {
        std::fs::write(dir.join(format!("IMG_{i}.jpg")), &real).expect("write");
    }
    // no relative altitude and no ground altitude given
    let e = read_photo_folder(&dir, None)
        .expect_err("height")
        .to_string();
    assert!(e.contains("--ground-alt-m"), "{e}");
    // with it, the heading is still missing
    let e = read_photo_folder(&dir, Some(200.0))
        .expect_err("heading")
        .to_string();
    assert!(e.contains("no heading"), "{e}");
    // a truncated photo is an error naming the file, not a panic
    std::fs::write(dir.join("IMG_2.jpg"), &real[..300]).expect("write");
    let e = read_photo_folder(&dir, Some(200.0))
        .expect_err("truncated")
        .to_string();
    assert!(e.contains("IMG_"), "{e}");
    // the command says it too, with a usage error
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["eval", "--dataset"])
        .arg(&dir)
        .args(["--out"])
        .arg(dir.join("out"))
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--ground-alt-m"), "{err}");
    assert!(!Path::new(&dir.join("out").join("summary.json")).exists());
}

/// What [`jpeg_with_exif`] writes besides the image.
struct Exif<'a> {
    orientation: u16,
    lat: f64,
    lon: f64,
    /// FocalLengthIn35mmFilm, mm.
    f35: u16,
    /// FocalLength, mm, and FocalPlaneXResolution, px per inch.
    focal_plane: Option<(f64, f64)>,
    /// drone-dji XMP attributes.
    xmp: &'a str,
    /// GPSSpeed and its GPSSpeedRef (K, M, N).
    speed: Option<(f64, u8)>,
}

/// The EXIF fields of [`Exif`] for an image of `cols` × `rows` (orientation, the stored size,
/// GPS, the focal lengths).
fn exif_fields(cols: u32, rows: u32, e: &Exif) -> Vec<exif::Field> {
    use exif::{Field, In, Rational, Tag, Value};
    let field = |tag: Tag, value: Value| Field {
        tag,
        ifd_num: In::PRIMARY,
        value,
    };
    let dms = |deg: f64| {
        let d = deg.abs();
        let m = (d - d.floor()) * 60.0;
        let s = (m - m.floor()) * 60.0;
        Value::Rational(vec![
            Rational::from((d.floor() as u32, 1)),
            Rational::from((m.floor() as u32, 1)),
            Rational::from(((s * 1e6).round() as u32, 1_000_000)),
        ])
    };
    let (lat, lon) = (e.lat, e.lon);
    let mut fields = vec![
        field(Tag::Orientation, Value::Short(vec![e.orientation])),
        field(Tag::PixelXDimension, Value::Long(vec![cols])),
        field(Tag::PixelYDimension, Value::Long(vec![rows])),
        field(Tag::FocalLengthIn35mmFilm, Value::Short(vec![e.f35])),
        field(
            Tag::GPSLatitudeRef,
            Value::Ascii(vec![if lat < 0.0 {
                b"S".to_vec()
            } else {
                b"N".to_vec()
            }]),
        ),
        field(Tag::GPSLatitude, dms(lat)),
        field(
            Tag::GPSLongitudeRef,
            Value::Ascii(vec![if lon < 0.0 {
                b"W".to_vec()
            } else {
                b"E".to_vec()
            }]),
        ),
        field(Tag::GPSLongitude, dms(lon)),
    ];
    if let Some((v, unit)) = e.speed {
        fields.push(field(Tag::GPSSpeedRef, Value::Ascii(vec![vec![unit]])));
        fields.push(field(
            Tag::GPSSpeed,
            Value::Rational(vec![Rational::from(((v * 1e3).round() as u32, 1000))]),
        ));
    }
    if let Some((mm, per_inch)) = e.focal_plane {
        let r = |v: f64| Value::Rational(vec![Rational::from(((v * 1e3).round() as u32, 1000))]);
        fields.push(field(Tag::FocalLength, r(mm)));
        fields.push(field(Tag::FocalPlaneXResolution, r(per_inch)));
        fields.push(field(Tag::FocalPlaneYResolution, r(per_inch)));
        fields.push(field(Tag::FocalPlaneResolutionUnit, Value::Short(vec![2])));
    }
    fields
}

/// [`Exif`]'s DJI-style XMP packet.
fn xmp_of(e: &Exif) -> String {
    format!(
        r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description rdf:about="" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" {}/></rdf:RDF></x:xmpmeta>"#,
        e.xmp
    )
}

/// A JPEG of `img` with an EXIF block ([`exif_fields`]) and a DJI-style XMP packet, both right
/// after SOI.
fn jpeg_with_exif(img: &opencv::core::Mat, e: &Exif) -> Vec<u8> {
    use opencv::prelude::{MatTraitConst, VectorToVec};
    let mut enc = opencv::core::Vector::<u8>::new();
    opencv::imgcodecs::imencode(".jpg", img, &mut enc, &opencv::core::Vector::new())
        .expect("encode");
    let enc = enc.to_vec();
    let fields = exif_fields(img.cols() as u32, img.rows() as u32, e);
    let mut w = exif::experimental::Writer::new();
    for f in &fields {
        w.push_field(f);
    }
    let mut tiff = std::io::Cursor::new(Vec::new());
    w.write(&mut tiff, false).expect("exif");
    let mut app1 = b"Exif\0\0".to_vec();
    app1.extend_from_slice(&tiff.into_inner());
    let xmp = xmp_of(e);
    let mut xmp_body = b"http://ns.adobe.com/xap/1.0/\0".to_vec();
    xmp_body.extend_from_slice(xmp.as_bytes());
    let mut out = enc[..2].to_vec();
    for body in [&app1, &xmp_body] {
        let len = u16::try_from(body.len() + 2).expect("segment length");
        out.extend_from_slice(&[0xFF, 0xE1]);
        out.extend_from_slice(&len.to_be_bytes());
        out.extend_from_slice(body);
    }
    out.extend_from_slice(&enc[2..]);
    out
}

/// A 16-bit grey TIFF of `img` (8-bit grey; each level stored as 4 counts above 30 000, as a
/// radiometric thermal camera's counts) in one uncompressed strip, with [`exif_fields`] in its
/// EXIF and GPS IFDs and the XMP packet in its XMLPacket field (tag 700), as thermal and
/// multispectral survey cameras write them.
fn tiff16_with_exif(img: &opencv::core::Mat, e: &Exif) -> Vec<u8> {
    use exif::{Field, In, Tag, Value};
    use opencv::prelude::MatTraitConst;
    let (cols, rows) = (img.cols() as u32, img.rows() as u32);
    let mut strip = Vec::with_capacity((cols * rows * 2) as usize);
    for r in 0..img.rows() {
        for c in 0..img.cols() {
            let g = *img.at_2d::<u8>(r, c).expect("px");
            strip.extend_from_slice(&(30_000 + 4 * u16::from(g)).to_le_bytes());
        }
    }
    let field = |tag: Tag, value: Value| Field {
        tag,
        ifd_num: In::PRIMARY,
        value,
    };
    let mut fields = exif_fields(cols, rows, e);
    fields.extend([
        field(Tag::ImageWidth, Value::Long(vec![cols])),
        field(Tag::ImageLength, Value::Long(vec![rows])),
        field(Tag::BitsPerSample, Value::Short(vec![16])),
        field(Tag::Compression, Value::Short(vec![1])),
        field(Tag::PhotometricInterpretation, Value::Short(vec![1])),
        field(Tag::SamplesPerPixel, Value::Short(vec![1])),
        field(Tag::RowsPerStrip, Value::Long(vec![rows])),
        field(Tag::PlanarConfiguration, Value::Short(vec![1])),
        field(
            Tag(exif::Context::Tiff, 700),
            Value::Byte(xmp_of(e).into_bytes()),
        ),
    ]);
    let strips = [strip.as_slice()];
    let mut w = exif::experimental::Writer::new();
    for f in &fields {
        w.push_field(f);
    }
    w.set_strips(&strips, In::PRIMARY);
    let mut out = std::io::Cursor::new(Vec::new());
    w.write(&mut out, true).expect("tiff");
    out.into_inner()
}

/// The first two Seneca frames at 800×600 (focal 1387.6 px at 2000 wide: 555 px, a 35 mm
/// equivalent of 24 mm) as photos in a fresh folder `name`, with EXIF orientation `orientation`
/// and the focal plane's `focal_plane` (FocalLength mm, FocalPlaneXResolution px per inch).
fn seneca_photos(
    name: &str,
    orientation: u16,
    focal_plane: Option<(f64, f64)>,
) -> (PathBuf, Vec<String>) {
    seneca_photos_as(name, orientation, focal_plane, false)
}

/// [`seneca_photos`], as 16-bit grey TIFFs ([`tiff16_with_exif`]) where `tiff16`.
fn seneca_photos_as(
    name: &str,
    orientation: u16,
    focal_plane: Option<(f64, f64)>,
    tiff16: bool,
) -> (PathBuf, Vec<String>) {
    use opencv::core::{Mat, Size};
    let seneca = shared_data("real/seneca_swinglet");
    let rows = vouch::eval::survey::read_frames(&seneca).expect("seneca");
    let dir = tmp(name);
    let mut files = Vec::new();
    for f in &rows[..2] {
        let full = opencv::imgcodecs::imread(
            seneca.join("images").join(&f.file).to_str().expect("path"),
            opencv::imgcodecs::IMREAD_COLOR,
        )
        .expect("read");
        let mut small = Mat::default();
        opencv::imgproc::resize(
            &full,
            &mut small,
            Size::new(800, 600),
            0.0,
            0.0,
            opencv::imgproc::INTER_AREA,
        )
        .expect("resize");
        let xmp = format!(
            r#"drone-dji:RelativeAltitude="{}" drone-dji:FlightYawDegree="{}" drone-dji:FlightRollDegree="{}" drone-dji:FlightPitchDegree="{}""#,
            f.rel_alt_m,
            f.flight_yaw_deg.expect("yaw"),
            f.flight_roll_deg.expect("roll"),
            f.flight_pitch_deg.expect("pitch"),
        );
        let e = Exif {
            orientation,
            lat: f.lat_deg,
            lon: f.lon_deg,
            f35: 24,
            focal_plane,
            xmp: &xmp,
            speed: None,
        };
        let (b, file) = if tiff16 {
            let mut gray = Mat::default();
            opencv::imgproc::cvt_color(&small, &mut gray, opencv::imgproc::COLOR_BGR2GRAY, 0)
                .expect("gray");
            let file = f.file.replace(".jpg", ".tif");
            (tiff16_with_exif(&gray, &e), file)
        } else {
            (jpeg_with_exif(&small, &e), f.file.clone())
        };
        std::fs::write(dir.join(&file), b).expect("write");
        files.push(file);
    }
    (dir, files)
}

/// A folder of 16-bit TIFFs carrying EXIF GPS and a drone XMP packet (a thermal survey
/// camera's) is a flight as its JPEGs are: the same rows, and the pair estimated near the JPEG
/// pair's step (the TIFFs' grey levels are the JPEGs' before their compression).
#[test]
fn a_folder_of_16_bit_tiffs_with_exif_is_a_flight() {
    let (tiffs, files) = seneca_photos_as("tiff16", 1, None, true);
    let (jpegs, _) = seneca_photos("tiff16-jpeg", 1, None);
    assert!(files.iter().all(|f| f.ends_with(".tif")), "{files:?}");
    let t = read_photo_folder(&tiffs, None).expect("tiffs");
    let j = read_photo_folder(&jpegs, None).expect("jpegs");
    assert_eq!(t.len(), 2);
    for (a, b) in t.iter().zip(&j) {
        assert_eq!(
            (a.lat_deg, a.lon_deg, a.rel_alt_m, a.flight_yaw_deg),
            (b.lat_deg, b.lon_deg, b.rel_alt_m, b.flight_yaw_deg)
        );
        assert_eq!(
            (a.width_px, a.height_px, a.focal_px),
            (b.width_px, b.height_px, b.focal_px)
        );
    }
    // through vouch eval, with the stated covariance of a photo log (--platform auto)
    let step = |dir: &Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
            .args(["eval", "--dataset"])
            .arg(dir)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let csv = std::fs::read_to_string(dir.join("out/pairs.csv")).expect("pairs.csv");
        let mut rd = csv::Reader::from_reader(csv.as_bytes());
        let hdr = rd.headers().expect("header").clone();
        let r = rd.records().next().expect("a pair").expect("row");
        let f = |n: &str| {
            let k = hdr.iter().position(|h| h == n).expect(n);
            r[k].parse::<f64>()
                .unwrap_or_else(|_| panic!("{n}: {:?} ({})", &r[k], dir.display()))
        };
        [f("dn_m"), f("de_m"), f("var_n_m2"), f("var_e_m2")]
    };
    let (a, b) = (step(&tiffs), step(&jpegs));
    let (sn, se) = ((a[2] + b[2]).sqrt(), (a[3] + b[3]).sqrt());
    assert!(
        (a[0] - b[0]).abs() <= 3.0 * sn && (a[1] - b[1]).abs() <= 3.0 * se,
        "TIFF {a:?} against JPEG {b:?}"
    );
}

#[test]
fn photos_with_a_quarter_turn_orientation_are_read_as_stored() {
    use opencv::core::Mat;
    use opencv::prelude::MatTraitConst;
    use vouch::eval::survey::{run_pairs, CameraMount};
    // photos whose EXIF says "turn a quarter to view" (6) or nothing (1)
    let (turned, files) = seneca_photos("rot6", 6, None);
    let (upright, _) = seneca_photos("rot1", 1, None);
    // the pixels are decoded as stored: the stored size, the same pixels as without EXIF
    let b = std::fs::read(turned.join(&files[0])).expect("photo");
    let m = vouch_hal::image::decode(&b, opencv::imgcodecs::IMREAD_COLOR, "rot6").expect("decode");
    assert_eq!((m.cols(), m.rows()), (800, 600));
    let u = vouch_hal::image::read(&upright.join(&files[0]), opencv::imgcodecs::IMREAD_COLOR)
        .expect("upright");
    let mut diff = Mat::default();
    opencv::core::absdiff(&m, &u, &mut diff).expect("diff");
    let d =
        opencv::core::norm(&diff, opencv::core::NORM_INF, &opencv::core::no_array()).expect("norm");
    assert_eq!(d, 0.0, "the orientation tag changes no pixel");
    // the rows carry the stored size and the set runs, as the upright one does
    let cfg = vouch::config::Config::default();
    let run = |dir: &Path| {
        let f = read_photo_folder(dir, None).expect("photos");
        assert_eq!((f[0].width_px, f[0].height_px), (800, 600));
        assert!(
            (f[0].focal_px - 24.0 / 43.266_615 * 1000.0).abs() < 0.01,
            "{}",
            f[0].focal_px
        );
        run_pairs(dir, &f, &cfg, CameraMount::Auto, |_, _| {}).expect("pairs")
    };
    let (pt, pu) = (run(&turned), run(&upright));
    assert_eq!(pt.len(), 1);
    assert!(pt[0].failure.is_none(), "{:?}", pt[0].failure);
    assert_eq!((pt[0].dn_m, pt[0].de_m), (pu[0].dn_m, pu[0].de_m));
}

#[test]
fn a_resized_photos_focal_plane_resolution_gives_way_to_its_35mm_equivalent() {
    use vouch::eval::photos::FocalSource;
    // 4.3 mm at the 4000 px sensor's 16 393.44 px per inch (2775 px) on photos resized to 800
    // wide, whose 35 mm equivalent (24 mm: 554.7 px at 800×600) is right
    let film = 24.0 / 43.266_615 * 1000.0;
    let (dir, files) = seneca_photos("focal", 1, Some((4.3, 16_393.44)));
    let m = read_meta(&dir.join(&files[0])).expect("meta");
    assert!((m.focal_px.expect("focal") - film).abs() < 0.01, "{m:?}");
    match m.focal_source {
        FocalSource::Film35OverFocalPlane { focal_plane_px } => {
            assert!(
                (focal_plane_px - 4.3 * 16_393.44 / 25.4).abs() < 0.1,
                "{m:?}"
            )
        }
        s => panic!("{s:?}"),
    }
    let f = read_photo_folder(&dir, None).expect("photos");
    assert!((f[1].focal_px - film).abs() < 0.01, "{}", f[1].focal_px);
    // vouch eval says so on stderr
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["eval", "--dataset"])
        .arg(&dir)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("2 of 2 photos")
            && err.contains("FocalPlaneXResolution gives 2775.3 px")
            && err.contains("FocalLengthIn35mmFilm 554.7 px"),
        "{err}"
    );
    // within 10 % of each other the focal plane's (the finer: the 35 mm value is whole mm)
    let per_inch = 560.0 / 4.3 * 25.4;
    let (dir, files) = seneca_photos("focal_agrees", 1, Some((4.3, per_inch)));
    let m = read_meta(&dir.join(&files[0])).expect("meta");
    assert_eq!(m.focal_source, FocalSource::FocalPlane);
    assert!((m.focal_px.expect("focal") - 560.0).abs() < 0.01, "{m:?}");
}

/// EXIF GPSSpeed is read in m/s from its unit (K km/h, M mph, N knots); an unknown unit leaves
/// it unknown. A folder of photos gives the wind's fit these speeds where it has no
/// frames_extra.csv (src/eval/wind.rs tests the fit on them).
#[test]
fn a_photo_s_gps_speed_is_read_in_metres_per_second() {
    let img = opencv::core::Mat::new_rows_cols_with_default(
        48,
        64,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(128.0),
    )
    .expect("image");
    let dir = tmp("speed");
    for (v, unit, want) in [
        (36.0, b'K', Some(10.0)),
        (10.0, b'N', Some(10.0 * 1852.0 / 3600.0)),
        (10.0, b'M', Some(4.4704)),
        (10.0, b'X', None),
        (500.0, b'K', None),
    ] {
        let b = jpeg_with_exif(
            &img,
            &Exif {
                orientation: 1,
                lat: 41.0,
                lon: -83.0,
                f35: 24,
                focal_plane: None,
                xmp: "",
                speed: Some((v, unit)),
            },
        );
        let p = dir.join("s.jpg");
        std::fs::write(&p, b).expect("write");
        let m = read_meta(&p).expect("meta");
        match (m.ground_speed_mps, want) {
            (Some(g), Some(w)) => assert!((g - w).abs() < 1e-6, "{v} {}: {g}", unit as char),
            (g, w) => assert_eq!(g, w, "{v} {}", unit as char),
        }
    }
}

/// A folder with both JPEGs and TIFFs (a multispectral drone's RGB photos beside its band
/// TIFFs) is read as its JPEGs; a folder whose consecutive photos share their GPS position (one
/// capture written as one TIFF per band) is refused with that reason.
#[test]
fn mixed_and_multiband_folders() {
    let (dir, files) = seneca_photos_as("mixed", 1, None, true);
    let (jpegs, jfiles) = seneca_photos("mixed-jpeg", 1, None);
    for f in &jfiles {
        std::fs::copy(jpegs.join(f), dir.join(f)).expect("copy");
    }
    let rows = read_photo_folder(&dir, None).expect("mixed");
    assert_eq!(
        rows.iter().map(|r| r.file.as_str()).collect::<Vec<_>>(),
        jfiles.iter().map(String::as_str).collect::<Vec<_>>()
    );
    // bands: the first capture twice, then the second
    let bands = tmp("bands");
    for (i, f) in [&files[0], &files[0], &files[1]].iter().enumerate() {
        std::fs::copy(dir.join(f), bands.join(format!("IMG_{i}_1.tif"))).expect("copy");
    }
    let e = read_photo_folder(&bands, None)
        .expect_err("bands")
        .to_string();
    assert!(e.contains("share their GPS position"), "{e}");
}
