//! Feature detectors, descriptors and spatial bucketing.

use opencv::core::{KeyPoint, Ptr, Vector, NORM_HAMMING, NORM_L2};
use opencv::features2d::{
    AKAZE_DescriptorType, FastFeatureDetector, FastFeatureDetector_DetectorType, Feature2D,
    GFTTDetector, KAZE_DiffusivityType, ORB_ScoreType, AKAZE, BRISK, KAZE, ORB, SIFT,
};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// A detector name this build cannot run, with what it can.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct UnknownDetector(pub String);

/// The detectors the thesis names that Debian's OpenCV 4.6 provides. SURF, BRIEF and FREAK live
/// in xfeatures2d, which Debian does not build: they are not offered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorKind {
    Orb,
    Sift,
    Akaze,
    Kaze,
    Brisk,
    /// FAST corners; matched by KLT, or by ORB descriptors computed at the FAST corners.
    Fast,
    /// Harris–Stephens corners (GFTT with the Harris score).
    Harris,
    /// Minimum-eigenvalue (Shi–Tomasi) corners.
    Mef,
}

pub const ALL_DETECTORS: [DetectorKind; 8] = [
    DetectorKind::Orb,
    DetectorKind::Sift,
    DetectorKind::Akaze,
    DetectorKind::Kaze,
    DetectorKind::Brisk,
    DetectorKind::Fast,
    DetectorKind::Harris,
    DetectorKind::Mef,
];

impl DetectorKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            DetectorKind::Orb => "orb",
            DetectorKind::Sift => "sift",
            DetectorKind::Akaze => "akaze",
            DetectorKind::Kaze => "kaze",
            DetectorKind::Brisk => "brisk",
            DetectorKind::Fast => "fast",
            DetectorKind::Harris => "harris",
            DetectorKind::Mef => "mef",
        }
    }
    /// Parses a detector name; the error explains what is available and why some are not.
    ///
    /// # Errors
    /// An unknown or unavailable name.
    pub fn parse(s: &str) -> Result<Self, UnknownDetector> {
        let k = s.to_ascii_lowercase();
        for d in ALL_DETECTORS {
            if d.as_str() == k {
                return Ok(d);
            }
        }
        match k.as_str() {
            "shi_tomasi" | "shi-tomasi" | "gftt" | "min_eigen" => Ok(DetectorKind::Mef),
            "surf" | "brief" | "freak" => Err(UnknownDetector(format!(
                "detector '{s}' needs OpenCV's xfeatures2d (opencv_contrib), which Debian's OpenCV 4.6 does not build; \
                 available: {}",
                Self::names()
            ))),
            _ => Err(UnknownDetector(format!(
                "unknown detector '{s}'; available: {}",
                Self::names()
            ))),
        }
    }
    pub fn names() -> String {
        ALL_DETECTORS
            .iter()
            .map(|d| d.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }
    /// True for the GFTT family (Harris, minimum eigenvalue).
    pub fn is_gftt(&self) -> bool {
        matches!(self, DetectorKind::Harris | DetectorKind::Mef)
    }
    /// True for detectors with their own descriptor.
    pub fn has_descriptor(&self) -> bool {
        !matches!(
            self,
            DetectorKind::Fast | DetectorKind::Harris | DetectorKind::Mef
        )
    }
    /// Norm for brute-force matching of this detector's descriptors (ORB descriptors for the corner
    /// detectors).
    pub fn norm(&self) -> i32 {
        match self {
            DetectorKind::Sift | DetectorKind::Kaze => NORM_L2,
            _ => NORM_HAMMING,
        }
    }
}

/// FAST segment-test threshold (gray levels) for FAST and ORB.
const FAST_THRESHOLD: i32 = 8;

/// Detector parameters that matter for speed and coverage.
#[derive(Clone, Copy, Debug)]
pub struct DetectorParams {
    /// How many candidates the detector may return before bucketing.
    pub candidates: i32,
    /// Minimum distance between corners (GFTT), px at detection scale.
    pub min_distance_px: f64,
}

/// Creates the OpenCV detector.
///
/// # Errors
/// OpenCV construction errors.
pub fn create_detector(kind: DetectorKind, p: &DetectorParams) -> opencv::Result<Ptr<Feature2D>> {
    let n = p.candidates.max(16);
    // Thresholds are permissive on purpose: low-contrast ground (sand, grass, water-worn rock)
    // gives weak responses, and the response-sorted bucketing that follows keeps the strongest
    // `max_features` anyway, so a strict absolute threshold only loses texture.
    Ok(match kind {
        DetectorKind::Orb => ORB::create(
            n,
            1.2,
            8,
            31,
            0,
            2,
            ORB_ScoreType::HARRIS_SCORE,
            31,
            FAST_THRESHOLD,
        )?
        .into(),
        DetectorKind::Sift => SIFT::create(n, 3, 0.01, 10.0, 1.6)?.into(),
        DetectorKind::Akaze => AKAZE::create(
            AKAZE_DescriptorType::DESCRIPTOR_MLDB,
            0,
            3,
            1e-4,
            4,
            4,
            KAZE_DiffusivityType::DIFF_PM_G2,
        )?
        .into(),
        DetectorKind::Kaze => {
            KAZE::create(false, false, 1e-4, 4, 4, KAZE_DiffusivityType::DIFF_PM_G2)?.into()
        }
        DetectorKind::Brisk => BRISK::create(10, 3, 1.0)?.into(),
        DetectorKind::Fast => FastFeatureDetector::create(
            FAST_THRESHOLD,
            true,
            FastFeatureDetector_DetectorType::TYPE_9_16,
        )?
        .into(),
        DetectorKind::Harris => {
            GFTTDetector::create(n, 0.01, p.min_distance_px, 3, true, 0.04)?.into()
        }
        DetectorKind::Mef => {
            GFTTDetector::create(n, 0.01, p.min_distance_px, 3, false, 0.04)?.into()
        }
    })
}

/// The descriptor extractor used for descriptor matching: the detector's own, or ORB's for corners.
///
/// # Errors
/// OpenCV construction errors.
pub fn create_describer(kind: DetectorKind, p: &DetectorParams) -> opencv::Result<Ptr<Feature2D>> {
    if kind.has_descriptor() {
        create_detector(kind, p)
    } else {
        Ok(ORB::create(
            p.candidates.max(16),
            1.2,
            8,
            31,
            0,
            2,
            ORB_ScoreType::HARRIS_SCORE,
            31,
            FAST_THRESHOLD,
        )?
        .into())
    }
}

/// A detection candidate: position (px at detection scale) and detector response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub x: f32,
    pub y: f32,
    pub response: f32,
}

/// Reusable buffers for bucketing.
#[derive(Default)]
pub struct Bucketing {
    scratch: Vec<(f32, usize, usize)>,
    per_cell: Vec<usize>,
    taken: Vec<bool>,
    /// Indices of the selected candidates, strongest first within each pass.
    pub selected: Vec<usize>,
}

impl Bucketing {
    /// Selects at most `max` candidates spread over a `cols × rows` grid of a `width × height`
    /// image: the strongest in each cell first (an equal share per cell), then the strongest of
    /// the rest. The result is in `self.selected`. Ties are broken by index, so it is
    /// deterministic.
    pub fn select(
        &mut self,
        cands: &[Candidate],
        width: f32,
        height: f32,
        cols: usize,
        rows: usize,
        max: usize,
    ) {
        let cells = (cols * rows).max(1);
        self.scratch.clear();
        for (i, c) in cands.iter().enumerate() {
            // a masked candidate (response −∞) is never selected
            if c.response == f32::NEG_INFINITY {
                continue;
            }
            let cx = ((c.x / width.max(1.0)) * cols as f32).clamp(0.0, cols as f32 - 1.0) as usize;
            let cy = ((c.y / height.max(1.0)) * rows as f32).clamp(0.0, rows as f32 - 1.0) as usize;
            self.scratch.push((c.response, cy * cols + cx, i));
        }
        // unstable sort: no scratch allocation per frame (the stable one allocates), and the
        // index tie-break makes the order total, so the result is the same
        self.scratch
            .sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)));
        let share = max.div_ceil(cells);
        self.per_cell.clear();
        self.per_cell.resize(cells, 0);
        self.taken.clear();
        self.taken.resize(self.scratch.len(), false);
        self.selected.clear();
        for (j, &(_, cell, i)) in self.scratch.iter().enumerate() {
            if self.selected.len() >= max {
                break;
            }
            if self.per_cell[cell] < share {
                self.per_cell[cell] += 1;
                self.taken[j] = true;
                self.selected.push(i);
            }
        }
        for (j, &(_, _, i)) in self.scratch.iter().enumerate() {
            if self.selected.len() >= max {
                break;
            }
            if !self.taken[j] {
                self.selected.push(i);
            }
        }
    }
}

/// A point detected on an image resized by 1/`f`, in the original's pixels: pixel i of the
/// resized image covers [i·f, (i+1)·f) of the original, so centres map with an offset.
pub fn unscale_point(p: opencv::core::Point2f, f: f32) -> opencv::core::Point2f {
    let off = 0.5 * (f - 1.0);
    opencv::core::Point2f::new(p.x * f + off, p.y * f + off)
}

/// Maps keypoints detected on an image resized by 1/`f` back to the original's pixels
/// (coordinates by [`unscale_point`], and sizes), in place.
///
/// # Errors
/// OpenCV vector access errors.
pub fn scale_keypoints(kps: &mut Vector<KeyPoint>, f: f32) -> opencv::Result<()> {
    if (f - 1.0).abs() < f32::EPSILON {
        return Ok(());
    }
    for i in 0..kps.len() {
        let mut kp = kps.get(i)?;
        let p = kp.pt();
        kp.set_pt(unscale_point(p, f));
        kp.set_size(kp.size() * f);
        kps.set(i, kp)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucketing_spreads_features_over_cells() {
        // 100 strong candidates in the top-left cell, 4 weak ones elsewhere
        let mut c: Vec<Candidate> = (0..100)
            .map(|i| Candidate {
                x: 1.0 + i as f32 * 0.01,
                y: 1.0,
                response: 10.0 + i as f32,
            })
            .collect();
        for (x, y) in [(60.0, 1.0), (1.0, 60.0), (60.0, 60.0), (61.0, 61.0)] {
            c.push(Candidate {
                x,
                y,
                response: 1.0,
            });
        }
        let mut b = Bucketing::default();
        b.select(&c, 100.0, 100.0, 2, 2, 8);
        assert_eq!(b.selected.len(), 8);
        // share = 2 per cell: 2 strongest of the crowded cell, every weak one, then the rest
        let weak = b.selected.iter().filter(|&&i| i >= 100).count();
        assert_eq!(weak, 4, "{:?}", b.selected);
        assert_eq!(b.selected[0], 99);
    }
}
