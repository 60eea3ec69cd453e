//! A folder of survey photos read through EXIF and XMP, on the real Caliterra JPEG (Canon
//! SX260 HS, EXIF GPS and focal-plane resolution, no drone XMP) and on copies of it carrying a
//! DJI-style XMP packet.

mod common;

use common::shared_data;
use std::path::Path;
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

/// A JPEG of `img` with an EXIF block (`orientation`, the stored size, GPS, the 35 mm
/// equivalent focal length `f35`) and a DJI-style XMP packet carrying `xmp` (drone-dji
/// attributes), both right after SOI.
fn jpeg_with_exif(
    img: &opencv::core::Mat,
    orientation: u16,
    lat: f64,
    lon: f64,
    f35: u16,
    xmp: &str,
) -> Vec<u8> {
    use exif::{Field, In, Rational, Tag, Value};
    use opencv::prelude::{MatTraitConst, VectorToVec};
    let mut enc = opencv::core::Vector::<u8>::new();
    opencv::imgcodecs::imencode(".jpg", img, &mut enc, &opencv::core::Vector::new())
        .expect("encode");
    let enc = enc.to_vec();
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
    let fields = [
        field(Tag::Orientation, Value::Short(vec![orientation])),
        field(Tag::PixelXDimension, Value::Long(vec![img.cols() as u32])),
        field(Tag::PixelYDimension, Value::Long(vec![img.rows() as u32])),
        field(Tag::FocalLengthIn35mmFilm, Value::Short(vec![f35])),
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
    let mut w = exif::experimental::Writer::new();
    for f in &fields {
        w.push_field(f);
    }
    let mut tiff = std::io::Cursor::new(Vec::new());
    w.write(&mut tiff, false).expect("exif");
    let mut app1 = b"Exif\0\0".to_vec();
    app1.extend_from_slice(&tiff.into_inner());
    let xmp = format!(
        r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description rdf:about="" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" {xmp}/></rdf:RDF></x:xmpmeta>"#
    );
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

#[test]
fn photos_with_a_quarter_turn_orientation_are_read_as_stored() {
    use opencv::core::{Mat, Size};
    use opencv::prelude::MatTraitConst;
    use vouch::eval::survey::{read_frames, run_pairs, CameraMount};
    // the first two Seneca frames at 800×600 (focal 1387.6 px at 2000 wide: 555 px, a 35 mm
    // equivalent of 24 mm), as photos whose EXIF says "turn a quarter to view" (6) or nothing (1)
    let seneca = shared_data("real/seneca_swinglet");
    let rows = read_frames(&seneca).expect("seneca");
    let folder = |name: &str, orientation: u16| {
        let dir = tmp(name);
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
            let b = jpeg_with_exif(&small, orientation, f.lat_deg, f.lon_deg, 24, &xmp);
            std::fs::write(dir.join(&f.file), b).expect("write");
        }
        dir
    };
    let (turned, upright) = (folder("rot6", 6), folder("rot1", 1));
    // the pixels are decoded as stored: the stored size, the same pixels as without EXIF
    let b = std::fs::read(turned.join(&rows[0].file)).expect("photo");
    let m = vouch_hal::image::decode(&b, opencv::imgcodecs::IMREAD_COLOR, "rot6").expect("decode");
    assert_eq!((m.cols(), m.rows()), (800, 600));
    let u = vouch_hal::image::read(
        &upright.join(&rows[0].file),
        opencv::imgcodecs::IMREAD_COLOR,
    )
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
