//! A plain folder of survey photos (DJI, Autel, Parrot, senseFly, …; JPEG, or TIFF as thermal
//! and multispectral cameras write it) read as a real flight: each photo's EXIF (GPS latitude, longitude and altitude; focal length, from the focal-plane
//! resolution or the 35 mm equivalent, the latter where the two disagree; image size and
//! orientation) and XMP (`RelativeAltitude`,
//! the gimbal's and the flight's roll, pitch and yaw, in whichever namespace the maker writes
//! them: `drone-dji:`, `drone-parrot:`, …) become the rows `frames.csv` would have held.
//!
//! EXIF through `kamadak-exif`, XMP through `roxmltree`; a JPEG's XMP packet is found by walking
//! its segments up to the image data (bounds-checked: a truncated or corrupt file is an error
//! naming it, never a panic), a TIFF's is its XMLPacket field (tag 700).

use super::survey::{bad, SurveyError, SurveyFrame};
use std::path::{Path, PathBuf};

/// JPEG photo file endings read from a folder (case-insensitive).
const JPEG_ENDINGS: [&str; 2] = ["jpg", "jpeg"];
/// TIFF photo file endings, read where a folder has no JPEG.
const TIFF_ENDINGS: [&str; 2] = ["tif", "tiff"];
/// A TIFF's XMLPacket field, where it carries its XMP.
const TIFF_XMP_TAG: u16 = 700;
/// The XMP APP1 segment's header.
const XMP_HEADER: &[u8] = b"http://ns.adobe.com/xap/1.0/\0";
/// The 35 mm frame's diagonal, mm.
const FULL_FRAME_DIAGONAL_MM: f64 = 43.266_615;
/// The focal-plane and 35 mm focal lengths disagree beyond this fraction (of the 35 mm one):
/// more than the 35 mm value's rounding to whole mm (2 % at 24 mm) and a sensor's aspect
/// against the diagonal's, much less than a resize leaves (1.8x on a 3600 px photo of a 2000 px
/// one, 2x at half size).
pub const FOCAL_DISAGREEMENT: f64 = 0.10;

/// Where a photo's focal length in px came from.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum FocalSource {
    /// None found.
    #[default]
    Unknown,
    /// `FocalLength` × `FocalPlaneXResolution` (with no 35 mm equivalent, or one that agrees
    /// within [`FOCAL_DISAGREEMENT`]).
    FocalPlane,
    /// `FocalLengthIn35mmFilm` scaled to the stored image's diagonal (no focal-plane resolution).
    Film35,
    /// `FocalLengthIn35mmFilm` scaled to the stored image, because the focal plane's value,
    /// `focal_plane_px`, disagreed with it by more than [`FOCAL_DISAGREEMENT`]: a resized photo
    /// keeps the sensor's `FocalPlaneXResolution` while its size and its 35 mm equivalent
    /// (a field of view) stay right.
    Film35OverFocalPlane { focal_plane_px: f64 },
}

/// The photos directly in `dir`, sorted by name: its JPEGs, or its TIFFs where it has no JPEG
/// (a camera that writes both, as a multispectral drone's RGB JPEGs beside its band TIFFs, is
/// read as the JPEGs' camera, one camera per set).
///
/// # Errors
/// An unreadable folder.
pub fn list_photos(dir: &Path) -> Result<Vec<PathBuf>, SurveyError> {
    let list = |endings: &[&str]| {
        vouch_hal::image::files_ending(dir, endings).map_err(|e| bad(dir, e.to_string()))
    };
    let jpegs = list(&JPEG_ENDINGS)?;
    if jpegs.is_empty() {
        list(&TIFF_ENDINGS)
    } else {
        Ok(jpegs)
    }
}

/// What one photo's metadata says.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PhotoMeta {
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    /// GPS altitude (above the datum the camera writes, usually mean sea level), m.
    pub gps_alt_m: Option<f64>,
    /// XMP height above the take-off point, m.
    pub relative_alt_m: Option<f64>,
    pub focal_px: Option<f64>,
    pub focal_source: FocalSource,
    /// As stored: the EXIF orientation is not applied (the pixels are read as stored, see
    /// [`vouch_hal::image::decode`]).
    pub width_px: Option<u32>,
    pub height_px: Option<u32>,
    /// EXIF orientation 5–8: a viewer shows the image turned a quarter (vouch does not turn it).
    pub quarter_turn: bool,
    pub gimbal_roll_deg: Option<f64>,
    pub gimbal_pitch_deg: Option<f64>,
    pub gimbal_yaw_deg: Option<f64>,
    pub flight_roll_deg: Option<f64>,
    pub flight_pitch_deg: Option<f64>,
    pub flight_yaw_deg: Option<f64>,
    /// EXIF GPSSpeed in m/s (its GPSSpeedRef: K km/h, the default, M mph, N knots); a speed
    /// beyond [`super::wind::MAX_SPEED_MPS`] is left unknown.
    pub ground_speed_mps: Option<f64>,
}

/// Reads one photo's EXIF and XMP.
///
/// # Errors
/// An unreadable file, a file that is neither a JPEG nor a TIFF, EXIF that cannot be parsed.
pub fn read_meta(path: &Path) -> Result<PhotoMeta, SurveyError> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, e.to_string()))?;
    parse_meta(&bytes).map_err(|e| bad(path, e))
}

/// A JPEG's or TIFF's EXIF and XMP from its bytes; values that are not finite are left unknown.
///
/// # Errors
/// Neither a JPEG nor a TIFF, a corrupt segment structure, EXIF or XMP that cannot be parsed.
pub fn parse_meta(bytes: &[u8]) -> Result<PhotoMeta, String> {
    let mut m = PhotoMeta::default();
    let tiff = bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*");
    let packet = if tiff { None } else { xmp_packet(bytes)? };
    let tiff_packet = exif_into(bytes, &mut m).map_err(|e| format!("EXIF: {e}"))?;
    if let Some(x) = packet.or(tiff_packet) {
        xmp_into(&x, &mut m).map_err(|e| format!("XMP: {e}"))?;
    }
    Ok(m)
}

/// The EXIF fields vouch reads into `m`; a TIFF's XMP packet (its tag 700) where it has one.
fn exif_into(bytes: &[u8], m: &mut PhotoMeta) -> Result<Option<String>, exif::Error> {
    use exif::{In, Tag, Value};
    let e = match exif::Reader::new().read_from_container(&mut std::io::Cursor::new(bytes)) {
        Ok(e) => e,
        // no EXIF at all: every field stays unknown (and is reported as missing)
        Err(exif::Error::NotFound(_)) => return Ok(None),
        Err(err) => return Err(err),
    };
    let field = |t: Tag| e.get_field(t, In::PRIMARY);
    let xmp = match field(Tag(exif::Context::Tiff, TIFF_XMP_TAG)).map(|f| &f.value) {
        Some(Value::Byte(v) | Value::Undefined(v, _)) => {
            Some(String::from_utf8_lossy(v).into_owned())
        }
        _ => None,
    };
    let rationals = |t: Tag| -> Option<Vec<f64>> {
        match &field(t)?.value {
            Value::Rational(v) => Some(v.iter().map(|r| r.to_f64()).collect::<Vec<_>>()),
            Value::SRational(v) => Some(v.iter().map(|r| r.to_f64()).collect()),
            _ => None,
        }
        // a zero denominator is no value
        .filter(|v| v.iter().all(|x| x.is_finite()))
    };
    let ascii = |t: Tag| -> Option<u8> {
        match &field(t)?.value {
            Value::Ascii(v) => v.first().and_then(|s| s.first()).copied(),
            _ => None,
        }
    };
    let uint = |t: Tag| field(t).and_then(|f| f.value.get_uint(0));
    let dms = |v: Vec<f64>| -> Option<f64> {
        match v.as_slice() {
            [d, mi, s] => Some(d + mi / 60.0 + s / 3600.0),
            [d] => Some(*d),
            _ => None,
        }
    };
    m.lat_deg = rationals(Tag::GPSLatitude).and_then(dms).map(|v| {
        if ascii(Tag::GPSLatitudeRef) == Some(b'S') {
            -v
        } else {
            v
        }
    });
    m.lon_deg = rationals(Tag::GPSLongitude).and_then(dms).map(|v| {
        if ascii(Tag::GPSLongitudeRef) == Some(b'W') {
            -v
        } else {
            v
        }
    });
    let below_sea = match &field(Tag::GPSAltitudeRef).map(|f| &f.value) {
        Some(Value::Byte(b)) => b.first() == Some(&1),
        _ => false,
    };
    m.gps_alt_m = rationals(Tag::GPSAltitude)
        .and_then(|v| v.first().copied())
        .map(|a| if below_sea { -a } else { a });
    let per_unit = match ascii(Tag::GPSSpeedRef) {
        Some(b'M') => Some(0.447_04),
        Some(b'N') => Some(1852.0 / 3600.0),
        Some(b'K') | None => Some(1.0 / 3.6),
        Some(_) => None,
    };
    m.ground_speed_mps = rationals(Tag::GPSSpeed)
        .and_then(|v| v.first().copied())
        .zip(per_unit)
        .map(|(v, k)| v * k)
        .filter(|v| (0.0..=super::wind::MAX_SPEED_MPS).contains(v));
    m.width_px = uint(Tag::PixelXDimension).or_else(|| uint(Tag::ImageWidth));
    m.height_px = uint(Tag::PixelYDimension).or_else(|| uint(Tag::ImageLength));
    m.quarter_turn = uint(Tag::Orientation).is_some_and(|o| (5..=8).contains(&o));
    let focal_mm = rationals(Tag::FocalLength).and_then(|v| v.first().copied());
    // pixels per mm on the focal plane (unit 2 = inch, 3 = cm, 4 = mm), for the image size the
    // resolution was written for (PixelXDimension)
    let per_mm = rationals(Tag::FocalPlaneXResolution)
        .and_then(|v| v.first().copied())
        .and_then(|r| match uint(Tag::FocalPlaneResolutionUnit).unwrap_or(2) {
            2 => Some(r / 25.4),
            3 => Some(r / 10.0),
            4 => Some(r),
            _ => None,
        })
        .filter(|r| *r > 0.0);
    let f35 = uint(Tag::FocalLengthIn35mmFilm)
        .map(f64::from)
        .filter(|f| *f > 0.0);
    let plane = focal_mm
        .zip(per_mm)
        .filter(|(f, _)| *f > 0.0)
        .map(|(f, r)| f * r);
    // the 35 mm equivalent scales the diagonal
    let film = f35
        .zip(m.width_px.zip(m.height_px))
        .map(|(f35, (w, h))| f35 / FULL_FRAME_DIAGONAL_MM * f64::from(w).hypot(f64::from(h)));
    (m.focal_px, m.focal_source) = match (plane, film) {
        (Some(p), Some(f)) if (p - f).abs() > FOCAL_DISAGREEMENT * f => (
            Some(f),
            FocalSource::Film35OverFocalPlane { focal_plane_px: p },
        ),
        (Some(p), _) => (Some(p), FocalSource::FocalPlane),
        (None, Some(f)) => (Some(f), FocalSource::Film35),
        (None, None) => (None, FocalSource::Unknown),
    };
    Ok(xmp)
}

/// The XMP packet of a JPEG: the APP1 segment with Adobe's XMP header, found by walking the
/// segments from SOI to SOS.
fn xmp_packet(b: &[u8]) -> Result<Option<String>, String> {
    if b.len() < 4 || b[0] != 0xFF || b[1] != 0xD8 {
        return Err("neither a JPEG (no SOI marker) nor a TIFF".into());
    }
    let mut i = 2usize;
    while i + 4 <= b.len() {
        if b[i] != 0xFF {
            return Err(format!("corrupt JPEG: no marker at byte {i}"));
        }
        let marker = b[i + 1];
        if marker == 0xFF {
            // fill byte
            i += 1;
            continue;
        }
        if marker == 0xDA || marker == 0xD9 {
            // image data (or the end): no metadata after this
            return Ok(None);
        }
        let len = usize::from(u16::from_be_bytes([b[i + 2], b[i + 3]]));
        let end = i + 2 + len;
        if len < 2 || end > b.len() {
            return Err(format!(
                "corrupt JPEG: segment at byte {i} runs past the end"
            ));
        }
        let body = &b[i + 4..end];
        if marker == 0xE1 && body.starts_with(XMP_HEADER) {
            let x = &body[XMP_HEADER.len()..];
            return Ok(Some(String::from_utf8_lossy(x).into_owned()));
        }
        i = end;
    }
    Err("truncated JPEG: it ends before the image data".into())
}

/// The XMP values vouch reads, by local name whatever the namespace prefix (DJI writes
/// `drone-dji:GimbalPitchDegree`, Parrot `drone-parrot:CameraPitchDegree`), as attributes or as
/// elements.
fn xmp_into(x: &str, m: &mut PhotoMeta) -> Result<(), roxmltree::Error> {
    let start = x.find("<x:xmpmeta").unwrap_or(0);
    let end = x
        .find("</x:xmpmeta>")
        .map_or(x.len(), |e| e + "</x:xmpmeta>".len());
    let doc = roxmltree::Document::parse(&x[start..end.max(start)])?;
    // senseFly (eMotion) writes its own names, in its own namespace: `Height` above take-off,
    // `Heading` (as the Seneca set's README finds: its EXIF GPSTrack, i.e. maybe the course
    // over ground), the aircraft's `RollAngle` and `PitchAngle` (sign conventions undocumented:
    // read as the flight angles, as that set's frames.csv reads them)
    // (its namespace known by its URI or by the prefix the packet gives it)
    let mut set = |ns: Option<&str>, prefix: Option<&str>, name: &str, v: &str| {
        let sensefly = [ns, prefix]
            .iter()
            .flatten()
            .any(|n| n.to_ascii_lowercase().contains("sensefly"));
        let name = match (sensefly, name) {
            (true, "Height") => "RelativeAltitude",
            (true, "Heading") => "FlightYawDegree",
            (true, "RollAngle") => "FlightRollDegree",
            (true, "PitchAngle") => "FlightPitchDegree",
            _ => name,
        };
        let Some(v) = v
            .trim()
            .trim_start_matches('+')
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
        else {
            return;
        };
        let slot = match name {
            "RelativeAltitude" => &mut m.relative_alt_m,
            "GimbalRollDegree" | "CameraRollDegree" => &mut m.gimbal_roll_deg,
            "GimbalPitchDegree" | "CameraPitchDegree" => &mut m.gimbal_pitch_deg,
            "GimbalYawDegree" | "CameraYawDegree" => &mut m.gimbal_yaw_deg,
            "FlightRollDegree" => &mut m.flight_roll_deg,
            "FlightPitchDegree" => &mut m.flight_pitch_deg,
            "FlightYawDegree" => &mut m.flight_yaw_deg,
            _ => return,
        };
        if slot.is_none() {
            *slot = Some(v);
        }
    };
    for n in doc.descendants().filter(|n| n.is_element()) {
        let prefix = |uri: Option<&str>| uri.and_then(|u| n.lookup_prefix(u));
        for a in n.attributes() {
            set(a.namespace(), prefix(a.namespace()), a.name(), a.value());
        }
        if let Some(t) = n.text() {
            let ns = n.tag_name().namespace();
            set(ns, prefix(ns), n.tag_name().name(), t);
        }
    }
    Ok(())
}

/// A folder of photos as a real flight: one row per photo, in name order.
///
/// The height is XMP's `RelativeAltitude` (above take-off) where the photos have it, else the
/// GPS altitude minus `ground_alt_m` (the ground's altitude on the same datum). The heading is
/// required (the flight's or the gimbal's yaw): without it the north/east direction of a step
/// is unknown.
///
/// # Errors
/// No photos, a photo without GPS, focal length, size, height or heading (naming the photo and
/// what it lacks).
pub fn read_photo_folder(
    dir: &Path,
    ground_alt_m: Option<f64>,
) -> Result<Vec<SurveyFrame>, SurveyError> {
    let photos = list_photos(dir)?;
    if photos.len() < 2 {
        return Err(bad(
            dir,
            format!(
                "{} photos (JPEG, TIFF) here and no frames.csv: a pair needs two",
                photos.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(photos.len());
    // (photo, focal plane's px, 35 mm's px) of the first whose two focal lengths disagree, and
    // how many do
    let mut disagree: Option<(&Path, f64, f64)> = None;
    let mut n_disagree = 0usize;
    for p in &photos {
        let m = read_meta(p)?;
        if let (FocalSource::Film35OverFocalPlane { focal_plane_px }, Some(f)) =
            (m.focal_source, m.focal_px)
        {
            n_disagree += 1;
            disagree.get_or_insert((p, focal_plane_px, f));
        }
        let missing = |what: &str| bad(p, format!("no {what} in its EXIF/XMP"));
        let (lat_deg, lon_deg) = m
            .lat_deg
            .zip(m.lon_deg)
            .ok_or_else(|| missing("GPS position"))?;
        let rel_alt_m = match (m.relative_alt_m, m.gps_alt_m, ground_alt_m) {
            (Some(r), ..) => r,
            (None, Some(a), Some(g)) => a - g,
            (None, None, Some(_)) => return Err(missing("GPS altitude")),
            (None, _, None) => {
                return Err(bad(
                    p,
                    "no XMP RelativeAltitude (height above take-off): give --ground-alt-m, the ground's altitude on the GPS's datum",
                ))
            }
        };
        let focal_px = m.focal_px.ok_or_else(|| {
            missing(
                "focal length (FocalLength with FocalPlaneXResolution, or FocalLengthIn35mmFilm)",
            )
        })?;
        let (w, h) = m
            .width_px
            .zip(m.height_px)
            .ok_or_else(|| missing("image size"))?;
        // the stored size, not the one a viewer turns to for an EXIF orientation 5–8: the
        // images are decoded as stored (the sensor's axes, which its focal-plane resolution and
        // the heading, image up, refer to), so the camera model stays the sensor's
        let (width_px, height_px) = (w, h);
        if m.flight_yaw_deg.is_none() && m.gimbal_yaw_deg.is_none() {
            return Err(bad(
                p,
                "no heading (XMP FlightYawDegree or GimbalYawDegree): the direction of a step is unknown; write a frames.csv with flight_yaw_deg",
            ));
        }
        let file = p
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        out.push(SurveyFrame {
            file,
            lat_deg,
            lon_deg,
            rel_alt_m,
            gimbal_pitch_deg: m.gimbal_pitch_deg,
            gimbal_yaw_deg: m.gimbal_yaw_deg,
            flight_yaw_deg: m.flight_yaw_deg,
            flight_roll_deg: m.flight_roll_deg,
            flight_pitch_deg: m.flight_pitch_deg,
            focal_px,
            width_px,
            height_px,
            range_m: None,
            crab_deg: 0.0,
            crab_var_rad2: 0.0,
            ground_speed_mps: m.ground_speed_mps,
            air_speed_mps: None,
        });
    }
    // a multispectral camera writes each capture as one photo per band, at one position: those
    // are not a flight's consecutive photos
    let same = out
        .windows(2)
        .filter(|w| (w[0].lat_deg, w[0].lon_deg) == (w[1].lat_deg, w[1].lon_deg))
        .count();
    if out.len() > 2 && 2 * same >= out.len() - 1 {
        return Err(bad(
            dir,
            format!(
                "{same} of {} consecutive photos share their GPS position: the bands of one capture (a multispectral camera's)? Give one band's photos in a folder of their own",
                out.len() - 1
            ),
        ));
    }
    if let Some((p, plane, film)) = disagree {
        eprintln!(
            "warning: {n_disagree} of {} photos (the first {}): FocalLength × FocalPlaneXResolution gives {plane:.1} px, FocalLengthIn35mmFilm {film:.1} px at the stored size ({:+.0} %): the 35 mm equivalent is used (a resized photo keeps the sensor's focal-plane resolution); give frames.csv with focal_px to choose",
            photos.len(),
            p.display(),
            (plane / film - 1.0) * 100.0
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xmp_by_local_name_as_attribute_or_element() {
        let x = r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
<rdf:Description xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" drone-dji:RelativeAltitude="+50.20" drone-dji:GimbalPitchDegree="-90.0" drone-dji:FlightYawDegree="+12.5">
<drone-dji:FlightRollDegree>1.5</drone-dji:FlightRollDegree></rdf:Description></rdf:RDF></x:xmpmeta>"#;
        let mut m = PhotoMeta::default();
        xmp_into(x, &mut m).expect("xmp");
        assert_eq!(m.relative_alt_m, Some(50.2));
        assert_eq!(m.gimbal_pitch_deg, Some(-90.0));
        assert_eq!(m.flight_yaw_deg, Some(12.5));
        assert_eq!(m.flight_roll_deg, Some(1.5));
        assert_eq!(m.flight_pitch_deg, None);
    }

    /// senseFly's own names in its namespace (the Seneca set's photos; known here by its
    /// prefix), and the same local names in another namespace not read as them.
    #[test]
    fn sensefly_xmp_is_read() {
        let x = r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
<rdf:Description xmlns:Camera="http://pix4d.com/camera/1.0/" xmlns:senseFly="http://www.example.com/eMotion/1.0/" senseFly:Height="70.7" senseFly:Heading="55.3" senseFly:RollAngle="-2.3" senseFly:PitchAngle="5.4" Camera:Height="9.9"/>
</rdf:RDF></x:xmpmeta>"#;
        let mut m = PhotoMeta::default();
        xmp_into(x, &mut m).expect("xmp");
        assert_eq!(m.relative_alt_m, Some(70.7));
        assert_eq!(m.flight_yaw_deg, Some(55.3));
        assert_eq!(m.flight_roll_deg, Some(-2.3));
        assert_eq!(m.flight_pitch_deg, Some(5.4));
        let other = x
            .replace(r#" Camera:Height="9.9""#, "")
            .replace("senseFly:", "Camera:");
        let mut m = PhotoMeta::default();
        xmp_into(&other, &mut m).expect("xmp");
        assert_eq!(m.relative_alt_m, None);
        assert_eq!(m.flight_yaw_deg, None);
    }

    #[test]
    fn corrupt_jpegs_are_errors() {
        assert!(xmp_packet(b"GIF89a").is_err());
        // a segment whose length runs past the end
        assert!(xmp_packet(&[0xFF, 0xD8, 0xFF, 0xE1, 0x40, 0x00, 1, 2]).is_err());
        assert!(xmp_packet(&[0xFF, 0xD8, 0x00, 0x00, 0x00]).is_err());
        // no metadata before the image data
        assert_eq!(xmp_packet(&[0xFF, 0xD8, 0xFF, 0xDA, 0, 2]), Ok(None));
    }
}
