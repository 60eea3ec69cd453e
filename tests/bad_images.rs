//! Black, saturated, featureless, tiny, mismatched and corrupt images give a reasoned
//! "no estimate", never a panic.

mod common;

use opencv::core::{Mat, Scalar, CV_8UC1, CV_8UC3};
use opencv::prelude::*;
use vouch::core::NoEstimate;
use vouch::frontend::{FrameOutcome, FrontEnd, FrontEndConfig, ALL_DETECTORS};

fn uniform(rows: i32, cols: i32, v: f64, typ: i32) -> Mat {
    Mat::new_rows_cols_with_default(rows, cols, typ, Scalar::all(v)).expect("mat")
}

fn reason(o: FrameOutcome) -> Option<NoEstimate> {
    match o {
        FrameOutcome::NoEstimate { reason, .. } => Some(reason),
        _ => None,
    }
}

#[test]
fn every_detector_reasons_about_bad_frames() {
    let tex = vouch_sim::GroundTexture::procedural(3, 1024, 0.1).expect("texture");
    let scene = common::Scene::new(&tex, 320, 240, 300.0);
    let good = scene.render(nalgebra::Vector3::new(0.0, 0.0, -30.0), Default::default());
    // a low-amplitude stripe pattern: not dark, but no corners
    let mut ramp = uniform(240, 320, 120.0, CV_8UC1);
    for r in 0..240 {
        for c in 0..320 {
            *ramp.at_2d_mut::<u8>(r, c).expect("px") = 120 + ((c / 40) % 2) as u8;
        }
    }
    for det in ALL_DETECTORS {
        let cfg = FrontEndConfig {
            detector: det,
            ..FrontEndConfig::default()
        };
        let mut fe = FrontEnd::new(cfg, None).expect("front end");
        let cases: [(Mat, NoEstimate); 6] = [
            (uniform(240, 320, 0.0, CV_8UC1), NoEstimate::Dark),
            (uniform(240, 320, 255.0, CV_8UC3), NoEstimate::Saturated),
            (uniform(240, 320, 128.0, CV_8UC1), NoEstimate::Featureless),
            (uniform(8, 8, 128.0, CV_8UC1), NoEstimate::TooSmall),
            (Mat::default(), NoEstimate::TooSmall),
            (ramp.clone(), NoEstimate::Featureless),
        ];
        for (img, want) in cases.iter() {
            let o = fe.push_frame(img).expect("no OpenCV error");
            assert_eq!(reason(o), Some(*want), "{}: {o:?}", det.as_str());
        }
        // a good frame after the bad ones starts a chain; a different size is a mismatch
        assert!(
            matches!(
                fe.push_frame(&good).expect("ok"),
                FrameOutcome::First { .. }
            ),
            "{}",
            det.as_str()
        );
        let bigger = scene.render(nalgebra::Vector3::new(0.0, 0.0, -30.0), Default::default());
        let mut resized = Mat::default();
        opencv::imgproc::resize_def(&bigger, &mut resized, opencv::core::Size::new(400, 300))
            .expect("resize");
        let o = fe.push_frame(&resized).expect("ok");
        assert_eq!(
            reason(o),
            Some(NoEstimate::SizeMismatch),
            "{}: {o:?}",
            det.as_str()
        );
        // a dark frame between two good ones is skipped and the pair uses the last good frame
        let _ = fe.push_frame(&good).expect("ok");
        let before = fe.push_frame(&good).expect("ok");
        assert!(
            matches!(before, FrameOutcome::Pair { .. }),
            "{}: {before:?}",
            det.as_str()
        );
        let dark = fe.push_frame(&uniform(240, 320, 3.0, CV_8UC1)).expect("ok");
        assert_eq!(reason(dark), Some(NoEstimate::Dark));
        match fe.push_frame(&good).expect("ok") {
            FrameOutcome::Pair {
                prev_index,
                cur_index,
            } => assert_eq!(cur_index, prev_index + 2, "{}", det.as_str()),
            o => panic!(
                "{}: expected a pair across the dark frame, got {o:?}",
                det.as_str()
            ),
        }
    }
}

#[test]
fn corrupt_image_bytes_are_an_error_value() {
    let bytes: Vec<u8> = (0..4096u32).map(|i| (i * 7919 % 251) as u8).collect();
    let buf = opencv::core::Vector::<u8>::from_slice(&bytes);
    let img =
        opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_GRAYSCALE).unwrap_or_default();
    let mut fe = FrontEnd::new(FrontEndConfig::default(), None).expect("front end");
    assert_eq!(
        reason(fe.push_frame(&img).expect("ok")),
        Some(NoEstimate::TooSmall)
    );
    // 16-bit input is a setting error, not a panic
    let deep = uniform(100, 100, 5.0, opencv::core::CV_16UC1);
    assert!(fe.push_frame(&deep).is_err());
}
