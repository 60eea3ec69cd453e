//! `vouch characterize`: the thesis's Table 2.4 procedure. From one image (a file, or a frame
//! rendered by the simulator): 50 "original" keypoints spread uniformly over the image (the
//! strongest per cell of a 10×5 grid); N perturbed copies (brightness ×0.6–1.4, additive noise at
//! SNR 5–40 dB, Gaussian blur σ 1–4 px, each drawn per copy, seeded); in each copy the detector
//! runs again and the nearest keypoint within `--radius-px` of each original is taken; the Type A
//! standard deviation of those positions gives u_ε, u_η per detector. A keypoint found in fewer
//! than 70 % of the copies (the thesis: 700 of 1000) does not count; a detector with no such
//! keypoint is "n.a.".

use super::CliError;
use crate::frontend::detect::{create_detector, DetectorParams};
use crate::frontend::DetectorKind;
use clap::Args;
use opencv::core::{KeyPoint, Mat, Vector};
use opencv::features2d::Feature2DTrait;
use opencv::prelude::*;
use serde_json::json;
use std::path::PathBuf;
use vouch_sim::conditions::{apply, ConditionBuffers, ImageConditions, Lighting};
use vouch_sim::rng::SplitMix64;

#[derive(Args, Debug)]
pub struct CharacterizeArgs {
    /// Image to characterise on (default: a frame rendered over the procedural texture, 640×480).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Comma-separated detectors.
    #[arg(long, default_value = "orb,sift,harris,mef,fast,brisk,akaze")]
    pub detectors: String,
    /// Perturbed copies (thesis: 1000).
    #[arg(long, default_value_t = 1000)]
    pub copies: usize,
    /// Original keypoints (thesis: 50).
    #[arg(long, default_value_t = 50)]
    pub keypoints: usize,
    /// Search radius around each original keypoint, px.
    #[arg(long, default_value_t = 5.0)]
    pub radius_px: f64,
    /// Fraction of copies in which a keypoint must be found (thesis: 0.7).
    #[arg(long, default_value_t = 0.7)]
    pub min_found: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value = "out/characterize")]
    pub out: PathBuf,
}

fn gray_of(img: &Mat) -> Result<Mat, CliError> {
    let mut g = Mat::default();
    crate::frontend::preprocess::to_gray(img, &mut g)
        .map_err(|e| CliError::failed(e.to_string()))?;
    Ok(g)
}

fn detect(det: DetectorKind, img: &Mat) -> Result<Vec<(f32, f32, f32)>, CliError> {
    let mut d = create_detector(
        det,
        &DetectorParams {
            candidates: 4000,
            min_distance_px: 4.0,
        },
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    let mut kps = Vector::<KeyPoint>::new();
    d.detect(img, &mut kps, &opencv::core::no_array())
        .map_err(|e| CliError::failed(e.to_string()))?;
    Ok(kps
        .iter()
        .map(|k| (k.pt().x, k.pt().y, k.response()))
        .collect())
}

/// # Errors
/// Missing or undecodable image, bad arguments.
pub fn run(a: &CharacterizeArgs) -> Result<(), CliError> {
    opencv::core::set_num_threads(1).map_err(|e| CliError::failed(e.to_string()))?;
    if !(0.0..=1.0).contains(&a.min_found)
        || a.copies == 0
        || a.keypoints == 0
        || a.radius_px <= 0.0
    {
        return Err(CliError::usage(
            "need copies ≥ 1, keypoints ≥ 1, radius > 0 and min_found in [0, 1]",
        ));
    }
    let base = match &a.image {
        Some(p) => gray_of(&super::pair::read_image(p)?)?,
        None => {
            let tex = vouch_sim::GroundTexture::procedural(a.seed, 2048, 0.09)
                .map_err(|e| CliError::failed(e.to_string()))?;
            let r = vouch_sim::Renderer::new(&tex).map_err(|e| CliError::failed(e.to_string()))?;
            let cam = vouch_sim::CameraModel {
                focal_px: 554.0,
                cx_px: 320.0,
                cy_px: 240.0,
                width_px: 640,
                height_px: 480,
                r_cam_to_body: crate::core::Mount::downward().r_cam_to_body,
            };
            let mut m = Mat::default();
            r.render(
                &nalgebra::Vector3::new(0.0, 0.0, -50.0),
                &nalgebra::Matrix3::identity(),
                &cam,
                &mut m,
            )
            .map_err(|e| CliError::failed(e.to_string()))?;
            m
        }
    };
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::failed(format!("{}: {e}", a.out.display())))?;
    let (w, h) = (base.cols() as f32, base.rows() as f32);
    // the perturbed copies, drawn once and shared by every detector
    let mut rng = SplitMix64::new(a.seed ^ 0xC4A2);
    let mut copies = Vec::with_capacity(a.copies);
    let mut buf = ConditionBuffers::default();
    eprintln!(
        "characterize: {} copies of a {}×{} image",
        a.copies,
        base.cols(),
        base.rows()
    );
    for i in 0..a.copies {
        let mut c = Mat::default();
        let gain = rng.range(0.6, 1.4);
        base.convert_to(&mut c, opencv::core::CV_8U, gain, 0.0)
            .map_err(|e| CliError::failed(e.to_string()))?;
        let cond = ImageConditions {
            lighting: Lighting::Noon,
            snr_db: Some(rng.range(5.0, 40.0)),
            blur_px: rng.range(1.0, 4.0),
            ..ImageConditions::default()
        };
        apply(
            &cond,
            &mut c,
            a.seed.wrapping_mul(1_000_003) ^ i as u64,
            &mut buf,
        )
        .map_err(|e| CliError::failed(e.to_string()))?;
        copies.push(c);
    }
    let mut rows = Vec::new();
    println!(
        "{:8} {:>8} {:>8} {:>10} {:>9}  thesis",
        "detector", "u_eps_px", "u_eta_px", "keypoints", "found_%"
    );
    for name in a
        .detectors
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
    {
        let det = DetectorKind::parse(name).map_err(|e| CliError::usage(e.0))?;
        // originals: the strongest per cell of a 10×5 grid (uniform spread), up to `keypoints`
        let all = detect(det, &base)?;
        let (gc, gr) = (10usize, 5usize);
        let mut best: Vec<Option<(f32, f32, f32)>> = vec![None; gc * gr];
        for k in &all {
            let cell = ((k.1 / h * gr as f32) as usize).min(gr - 1) * gc
                + ((k.0 / w * gc as f32) as usize).min(gc - 1);
            if best[cell].is_none_or(|b| k.2 > b.2) {
                best[cell] = Some(*k);
            }
        }
        let originals: Vec<(f32, f32)> = best
            .iter()
            .flatten()
            .take(a.keypoints)
            .map(|k| (k.0, k.1))
            .collect();
        let mut offsets: Vec<Vec<(f64, f64)>> = vec![Vec::new(); originals.len()];
        for c in &copies {
            let found = detect(det, c)?;
            for (o, offs) in originals.iter().zip(offsets.iter_mut()) {
                let near = found
                    .iter()
                    .map(|k| (f64::from(k.0 - o.0), f64::from(k.1 - o.1)))
                    .filter(|(dx, dy)| dx.hypot(*dy) <= a.radius_px)
                    .min_by(|p, q| p.0.hypot(p.1).total_cmp(&q.0.hypot(q.1)));
                if let Some(d) = near {
                    offs.push(d);
                }
            }
        }
        let need = (a.min_found * a.copies as f64).ceil() as usize;
        let qualified: Vec<&Vec<(f64, f64)>> =
            offsets.iter().filter(|o| o.len() >= need.max(2)).collect();
        let found_pct = 100.0 * offsets.iter().map(|o| o.len()).sum::<usize>() as f64
            / (originals.len().max(1) * a.copies) as f64;
        let thesis = crate::core::sources::table_2_4_px(det.as_str())
            .map_or("n.a.".to_string(), |v| format!("{v}"));
        if qualified.is_empty() {
            println!(
                "{:8} {:>8} {:>8} {:>10} {:>9.1}  {thesis}",
                det.as_str(),
                "n.a.",
                "n.a.",
                0,
                found_pct
            );
            rows.push(json!({"detector": det.as_str(), "u_eps_px": null, "u_eta_px": null, "keypoints": 0, "found_pct": found_pct, "originals": originals.len()}));
            continue;
        }
        // Type A: per keypoint the sample variance over copies, pooled over keypoints
        let (mut vx, mut vy) = (0.0, 0.0);
        for o in &qualified {
            let n = o.len() as f64;
            let (mx, my) = (
                o.iter().map(|p| p.0).sum::<f64>() / n,
                o.iter().map(|p| p.1).sum::<f64>() / n,
            );
            vx += o.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>() / (n - 1.0);
            vy += o.iter().map(|p| (p.1 - my).powi(2)).sum::<f64>() / (n - 1.0);
        }
        let q = qualified.len() as f64;
        let (ue, un) = ((vx / q).sqrt(), (vy / q).sqrt());
        println!(
            "{:8} {:>8.3} {:>8.3} {:>10} {:>9.1}  {thesis}",
            det.as_str(),
            ue,
            un,
            qualified.len(),
            found_pct
        );
        rows.push(json!({"detector": det.as_str(), "u_eps_px": ue, "u_eta_px": un, "keypoints": qualified.len(), "found_pct": found_pct, "originals": originals.len(),
            "config": format!("[uncertainty]\npixel_sigma = \"fixed\"\nu_pixel_px = {:.3}\n", ue.max(un))}));
    }
    let j = json!({
        "copies": a.copies, "radius_px": a.radius_px, "min_found": a.min_found, "seed": a.seed,
        "image": a.image.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "rendered procedural 640x480".into()),
        "detectors": rows,
        "use": "paste a detector's `config` into a vouch config to use its u as u_eps = u_eta (the larger of the two)",
    });
    let p = a.out.join("characterize.json");
    std::fs::write(&p, serde_json::to_string_pretty(&j).unwrap_or_default())
        .map_err(|e| CliError::failed(format!("{}: {e}", p.display())))?;
    eprintln!("wrote {}", p.display());
    Ok(())
}
