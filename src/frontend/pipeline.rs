//! The per-frame pipeline: load → detect → associate (match or track) → fit (RANSAC) → commit.
//! Each stage is a public method so benchmarks can time it alone; [`FrontEnd::push_frame`] runs
//! them in order.

use super::corners::{CornerFinder, CornerParams};
use super::detect::{
    create_describer, create_detector, scale_keypoints, unscale_point, Bucketing, Candidate,
    DetectorKind, DetectorParams,
};
use super::klt_pyramid::KltPyramid;
use super::phase::PhaseAligner;
use super::preprocess::{apply_builtin, stretch_contrast, to_gray, Preprocess, PreprocessKind};
use crate::core::{KeypointPair, NoEstimate, PairObservation};
use opencv::calib3d;
use opencv::core::{
    self as cvcore, DMatch, KeyPoint, Mat, Point2f, Ptr, Size, TermCriteria, Vector,
};
use opencv::features2d::{BFMatcher, Feature2D, Feature2DTrait};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::video;
use serde::{Deserialize, Serialize};

/// How correspondences between frames are found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Association {
    /// Descriptor matching for detectors that have descriptors, KLT for the corner detectors.
    Auto,
    /// Pyramidal Lucas–Kanade tracking of the earlier frame's features.
    Klt,
    /// Brute-force descriptor matching (ORB descriptors for FAST/Harris/MEF corners).
    Descriptor,
}

/// Image sanity checks; failing one gives a reasoned "no estimate".
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageChecks {
    /// Smallest accepted width and height, px.
    pub min_size_px: i32,
    /// A frame whose mean gray level is at or below this is dark (0–255).
    pub dark_mean_max: f64,
    /// A frame whose mean gray level is at or above this is saturated (0–255).
    pub saturated_mean_min: f64,
    /// A frame whose gray-level standard deviation is at or below this is featureless.
    pub featureless_std_max: f64,
}

impl Default for ImageChecks {
    fn default() -> Self {
        Self {
            min_size_px: 32,
            dark_mean_max: 12.0,
            saturated_mean_min: 243.0,
            featureless_std_max: 2.0,
        }
    }
}

/// Front-end settings. Defaults are the real-time configuration (see README, "Speed").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrontEndConfig {
    pub detector: DetectorKind,
    pub association: Association,
    /// Features kept per frame after bucketing.
    pub max_features: usize,
    /// Bucketing grid.
    pub grid_cols: usize,
    pub grid_rows: usize,
    /// Detection runs on the image scaled by this factor (0 < s ≤ 1); tracking and descriptor
    /// positions are mapped back to full resolution. 0 = automatic: the largest scale ≤ 1 that
    /// makes the longer image side at most `auto_detect_px`.
    pub detect_scale: f64,
    /// Target longer side of the detection image with `detect_scale = 0`, px.
    pub auto_detect_px: i32,
    /// Minimum corner spacing for Harris/MEF, px at detection scale.
    pub min_distance_px: f64,
    /// Brute-force cross-check (ignored when the ratio test is on).
    pub cross_check: bool,
    /// Lowe ratio test threshold; 0 turns it off.
    pub ratio_test: f32,
    /// KLT window side, px.
    pub klt_window_px: i32,
    /// KLT pyramid levels above the base.
    pub klt_levels: i32,
    /// Forward-backward KLT check: tracks whose round trip misses by more than this are dropped
    /// (px); 0 turns it off.
    pub klt_fb_max_px: f32,
    /// Compute the earlier frame's Scharr derivatives only in the tiles its tracked points'
    /// windows cover (the same values; `false`: every pixel of every level, as OpenCV's
    /// `buildOpticalFlowPyramid` does). At 1080p the base level's derivatives were most of
    /// the pyramid's cost (docs/speed.md).
    pub klt_sparse_derivatives: bool,
    /// Track again from the pair's own consensus when it lands farther than this from where the
    /// motion prior started the tracks (px, at any corner of the image); 0 never. On noisy,
    /// low-contrast frames some tracks end where they started, so a prior's error leaks into
    /// the measurement; tracked again from the consensus, only that consensus' own error does
    /// (the leak squared).
    pub klt_retrack_px: f64,
    /// Before KLT starts from a motion prior, correct the prior's translation by phase
    /// correlation of the two frames (the earlier warped by the prior, over a central square,
    /// [`super::phase`]): the start then no longer carries the prior's own error (an
    /// autopilot's velocity bias), which tracks on dim, noisy frames keep part of. A weak peak
    /// or a large offset leaves the prior as it is.
    pub klt_prior_phase: bool,
    /// Before KLT, match the earlier frame's grey levels to the later one's where the prior
    /// says they overlap (a gain and an offset, from the two regions' means and spreads; only
    /// where the prior was measured or corrected by phase correlation, so that the two regions
    /// are one, and only where the overlap's four quarters agree on the change). An
    /// auto-exposure step or a thermal camera's AGC between the frames otherwise defeats KLT,
    /// which compares grey levels as they are, and sends the pair to the slow fallbacks.
    pub klt_gain: bool,
    /// RANSAC homography inlier threshold, px (thesis: 2).
    pub ransac_threshold_px: f64,
    /// RANSAC iterations (thesis: 100).
    pub ransac_max_iters: i32,
    pub ransac_confidence: f64,
    pub min_features: usize,
    pub min_inliers: usize,
    /// When KLT from the attitude prior (or the configured descriptor match) fails, match the
    /// two frames coarsely (ORB on small images, rotation-invariant) and track again from that
    /// (a large shift, a turn); descriptor pairs take the coarse match's own correspondences.
    pub coarse_fallback: bool,
    /// A descriptor pair that succeeded is refined: its earlier frame's keypoints tracked by KLT
    /// at full resolution from the descriptor match's own homography, and that fit kept when it
    /// succeeds (path `descriptor_refined`). A descriptor keypoint sits on the detection
    /// image's pixel grid (at 640 px a third of the full-size resolution), and the keypoints'
    /// position errors of one pair share a part the residuals cannot show; KLT's are sub-pixel
    /// and independent (the front-end accuracy example's z² column).
    pub descriptor_refine: bool,
    /// When the coarse match at [`COARSE_MATCH_PX`] fails too, try it once more at twice that
    /// size (frames at least 1.25 times as large): texture the small image averaged away.
    pub coarse_fine: bool,
    /// When the ORB rungs fail too, a last rung with SIFT (Lowe's ratio test) at
    /// [`SIFT_RUNG_PX`]: a gradient-histogram descriptor keeps matching on low-contrast soil,
    /// crops and water where ORB's binary tests find too few inliers. Hundreds of ms; only
    /// pairs every other rung failed pay for it.
    pub coarse_sift: bool,
    /// Failed pairs through which the last good frame is kept as a second keyframe: a frame
    /// that fails against the previous one is tried against it too, so a bad frame or a
    /// blurred second costs a step, not the track (dark or unusable frames never replace the
    /// keyframe). 0 = only the previous frame.
    pub gap_frames: u32,
    /// Track and replenish (KLT association): a pair's inlier tracks are the next pair's
    /// features, and detection runs only when fewer than this fraction of `max_features` are
    /// left, adding corners in the grid's emptier cells away from the kept tracks. 0 detects
    /// anew on every frame.
    pub replenish_below: f64,
    /// Track and replenish keeps every forward–backward-checked track, not only the
    /// homography's inliers (the forward pipeline: off-floor points carry the parallax the
    /// essential matrix needs).
    pub keep_homography_outliers: bool,
    /// Contrast step applied to the detection image (not to the tracked image).
    pub preprocess: PreprocessKind,
    /// No features inside this rectangle, as fractions of the image [x0, y0, x1, y1] (e.g. a
    /// burned-in timestamp).
    pub mask_rect: Option<[f64; 4]>,
    pub checks: ImageChecks,
}

impl Default for FrontEndConfig {
    fn default() -> Self {
        Self {
            detector: DetectorKind::Mef,
            association: Association::Auto,
            max_features: 300,
            grid_cols: 8,
            grid_rows: 6,
            detect_scale: 0.0,
            auto_detect_px: 640,
            min_distance_px: 8.0,
            cross_check: true,
            ratio_test: 0.0,
            klt_window_px: 11,
            klt_levels: 3,
            klt_fb_max_px: 0.5,
            klt_sparse_derivatives: true,
            klt_retrack_px: 0.5,
            klt_prior_phase: true,
            klt_gain: true,
            ransac_threshold_px: 2.0,
            ransac_max_iters: 100,
            ransac_confidence: 0.995,
            min_features: 20,
            min_inliers: 12,
            coarse_fallback: true,
            descriptor_refine: true,
            coarse_fine: true,
            coarse_sift: true,
            gap_frames: 10,
            replenish_below: 0.8,
            keep_homography_outliers: false,
            preprocess: PreprocessKind::Auto,
            mask_rect: None,
            checks: ImageChecks::default(),
        }
    }
}

impl FrontEndConfig {
    /// The front end of the essential-matrix pipeline: descriptors matched brute force with a
    /// ratio test, no contrast step (eq 2.17 is a separate preprocessing), at least 8 inliers,
    /// detection at `detect_scale`, an optional mask; consecutive frames only (no anchor: the
    /// forward pipeline chains every pair and uses a pair's matches even when the ground-plane
    /// homography fails).
    ///
    /// With `association` KLT (or auto and a corner detector), corners are tracked and
    /// replenished as in the downward front end, and a pair KLT loses is re-acquired by the
    /// coarse ORB match: descriptors only then.
    pub fn for_essential(
        detector: DetectorKind,
        association: Association,
        max_features: usize,
        ratio_test: f32,
        detect_scale: f64,
        mask_rect: Option<[f64; 4]>,
    ) -> Self {
        let association = match association {
            Association::Auto if !detector.has_descriptor() => Association::Klt,
            Association::Auto => Association::Descriptor,
            a => a,
        };
        Self {
            detector,
            association,
            detect_scale,
            max_features,
            ratio_test,
            min_inliers: 8,
            // descriptor matches stand when the floor's homography fails (the essential
            // matrix reads them): no coarse match replaces them
            coarse_fallback: association != Association::Descriptor,
            // the forward pipeline's descriptor matches are measured as they are (SUBVO's
            // figures are with them)
            descriptor_refine: false,
            gap_frames: 0,
            keep_homography_outliers: true,
            // the consensus of a forward camera's tracks is the floor's homography, which
            // puts every point off the floor (the parallax E needs) at the wrong start: on
            // SUBVO part 1 (MEF, floor motion) tracking again from it took the Sim(2) ATE
            // from 0.059 to 0.123 m (docs/underwater.md)
            klt_retrack_px: 0.0,
            // a forward camera's image does not move as one translation: the prior (the
            // attitude's rotation) is not corrected by one
            klt_prior_phase: false,
            preprocess: PreprocessKind::None,
            mask_rect,
            ..Self::default()
        }
    }

    /// The association actually used.
    pub fn effective_association(&self) -> Association {
        match self.association {
            Association::Auto if self.detector.has_descriptor() => Association::Descriptor,
            Association::Auto => Association::Klt,
            a => a,
        }
    }
}

/// Front-end failure that is not a property of the images (an OpenCV error or bad settings).
#[derive(Debug, thiserror::Error)]
pub enum FrontEndError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("front-end setting {key}: {msg}")]
    Setting { key: &'static str, msg: String },
}

/// What one pushed frame gave.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameOutcome {
    /// First usable frame: nothing to pair with yet.
    First { index: u64 },
    /// A pair was measured; read it with [`FrontEnd::observation`].
    Pair { prev_index: u64, cur_index: u64 },
    /// No estimate for this frame. With `usable` the frame still becomes the next pair's earlier
    /// frame; without, the earlier frame is kept.
    NoEstimate {
        prev_index: Option<u64>,
        cur_index: u64,
        reason: NoEstimate,
        usable: bool,
    },
}

#[derive(Default)]
struct FrameBuf {
    gray: Mat,
    /// KLT pyramid of `gray` (with derivatives where KLT reads them), built once per frame
    /// (with descriptors, only when a failed pair falls back to KLT).
    klt: KltPyramid,
    /// `klt` is this frame's.
    pyr_ready: bool,
    kps: Vector<KeyPoint>,
    pts: Vector<Point2f>,
    desc: Mat,
    /// This frame's features per coarse rung (index of [`COARSE_RUNGS`]) it went through, in
    /// the rung's image's px (cleared when the buffer takes a new frame): the next pair, whose
    /// earlier frame it is, reuses them.
    coarse: [Option<(Vector<KeyPoint>, Mat)>; COARSE_RUNGS.len()],
}

/// Camera model for undistorting keypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct Undistort {
    /// Camera matrix K.
    pub k: nalgebra::Matrix3<f64>,
    /// OpenCV distortion coefficients (k1, k2, p1, p2[, k3…]).
    pub dist: Vec<f64>,
}

/// The front end with all its reusable buffers.
pub struct FrontEnd {
    cfg: FrontEndConfig,
    assoc: Association,
    detector: Ptr<Feature2D>,
    describer: Option<Ptr<Feature2D>>,
    matcher: Option<Ptr<BFMatcher>>,
    undistort: Option<(Mat, Mat)>,
    custom: Option<Box<dyn Preprocess>>,
    bucketing: Bucketing,
    prev: FrameBuf,
    cur: FrameBuf,
    has_prev: bool,
    next_index: u64,
    prev_index: u64,
    /// The last good keyframe while a gap is open (pairs failing since it): each new frame
    /// that fails against the previous frame is tried against it too.
    anchor: FrameBuf,
    /// The anchor's index, while one is kept.
    anchor_index: Option<u64>,
    /// Failed pairs since the anchor.
    anchor_failed: u32,
    /// The motion prior from the anchor to the current frame.
    anchor_prior: Option<[[f64; 3]; 3]>,
    /// The last frame measured (a pair's later frame, or a chain's first): only it becomes an
    /// anchor.
    last_good: Option<u64>,
    raw_kps: Vector<KeyPoint>,
    raw_pts: Vector<Point2f>,
    quality: Vec<f32>,
    corners: CornerFinder,
    cands: Vec<Candidate>,
    matches: Vector<DMatch>,
    knn: Vector<Vector<DMatch>>,
    src: Vector<Point2f>,
    dst: Vector<Point2f>,
    back: Vector<Point2f>,
    src_u: Vector<Point2f>,
    dst_u: Vector<Point2f>,
    status: Vector<u8>,
    status_back: Vector<u8>,
    err: Vector<f32>,
    mask: Mat,
    pre: Mat,
    tmp: Mat,
    tmp2: Mat,
    small: Mat,
    /// The kept tracks a replenishing detection starts from (full-resolution positions).
    kept_pts: Vector<Point2f>,
    /// Whether `small` holds the current frame at detection scale (made on demand: a tracked
    /// frame that needs no detection never resizes).
    small_ready: bool,
    /// Cells of the replenish occupancy grid that hold a kept track (cell side = the corner
    /// spacing at detection scale).
    occupied: Vec<bool>,
    clahe: Option<Ptr<imgproc::CLAHE>>,
    prior: Option<[[f64; 3]; 3]>,
    /// The last measured pair's homography: the next pair's motion prior when the caller gives
    /// none (constant image velocity).
    last_h: Option<[[f64; 3]; 3]>,
    /// How the last pair's correspondences were found.
    path: AssocPath,
    /// Where the last frame's time went.
    stages: StageTimes,
    /// Each coarse rung's detector (made on first use); the coarse match's inliers in
    /// full-image px.
    coarse: [Option<Ptr<Feature2D>>; COARSE_RUNGS.len()],
    coarse_src: Vector<Point2f>,
    coarse_dst: Vector<Point2f>,
    /// The first pass's tracks and inlier mask when tracking again from the consensus.
    retrack_src: Vector<Point2f>,
    retrack_dst: Vector<Point2f>,
    retrack_mask: Mat,
    /// KLT passes run from a pair's own consensus since the front end was made.
    retracks: u64,
    /// The earlier frame's base image mapped to the later one's grey levels, and its pyramid
    /// (tracked from in place of the earlier frame's own for one KLT pass).
    gain_img: Mat,
    gain_pyr: KltPyramid,
    /// Earlier frames whose grey levels were matched to the later one's before KLT
    /// ([`FrontEndConfig::klt_gain`]) since the front end was made.
    gain_matched: u64,
    /// Measured pairs by the path their correspondences took ([`AssocPath::ALL`] order), since
    /// the front end was made.
    path_counts: [u64; AssocPath::ALL.len()],
    /// The motion prior's translation corrected by phase correlation.
    phase: PhaseAligner,
    /// `prior` is a homography measured between the pair's own frames (a descriptor or coarse
    /// match), not a prediction: its translation is not corrected.
    prior_measured: bool,
    obs: PairObservation,
    /// A descriptor pair's observation while KLT is tried on its keypoints.
    obs_backup: PairObservation,
}

/// Where one frame's time went in [`FrontEnd::push_frame`], ms (for benchmarks).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StageTimes {
    /// Preprocessing, gray conversion, image checks, the KLT pyramid.
    pub load_ms: f64,
    /// The part of `load_ms` a custom preprocessing step took (eq 2.17 underwater).
    pub preprocess_ms: f64,
    /// Tracking or matching, the homography RANSAC, the fallbacks.
    pub associate_ms: f64,
    /// The part of `associate_ms` the KLT pyramids' derivatives took (computed where the
    /// tracks read them, [`FrontEndConfig::klt_sparse_derivatives`]).
    pub derivatives_ms: f64,
    /// Detection (the next pair's features; with descriptors, this frame's).
    pub detect_ms: f64,
    /// Whether detection ran on this frame (with track and replenish, only when the tracks
    /// ran low or the pair failed).
    pub detected: bool,
}

/// How a pair's correspondences were found (reported per pair).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AssocPath {
    /// No pair yet, or the pair failed before association.
    #[default]
    None,
    /// KLT from the attitude prior (or from no prior): the fast path.
    Klt,
    /// KLT failed from the attitude prior, and succeeded from a coarse rotation-invariant match
    /// (ORB on small images, RANSAC homography).
    KltCoarse,
    /// KLT failed from the coarse match too (a large turn: KLT's window does not rotate), and
    /// the coarse match's own inliers were measured.
    Coarse,
    /// Descriptor matching.
    Descriptor,
    /// Descriptor matching failed, and KLT from the motion prior tracked the frame's keypoints.
    DescriptorKlt,
    /// Descriptor matching, refined: the earlier frame's keypoints tracked by KLT from the
    /// match's homography ([`FrontEndConfig::descriptor_refine`]).
    DescriptorRefined,
}

impl AssocPath {
    /// Every path, each at its [`Self::index`].
    pub const ALL: [AssocPath; 7] = [
        AssocPath::None,
        AssocPath::Klt,
        AssocPath::KltCoarse,
        AssocPath::Coarse,
        AssocPath::Descriptor,
        AssocPath::DescriptorKlt,
        AssocPath::DescriptorRefined,
    ];

    /// This path's place in [`Self::ALL`].
    pub fn index(self) -> usize {
        match self {
            AssocPath::None => 0,
            AssocPath::Klt => 1,
            AssocPath::KltCoarse => 2,
            AssocPath::Coarse => 3,
            AssocPath::Descriptor => 4,
            AssocPath::DescriptorKlt => 5,
            AssocPath::DescriptorRefined => 6,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            AssocPath::None => "none",
            AssocPath::Klt => "klt",
            AssocPath::KltCoarse => "klt_coarse",
            AssocPath::Coarse => "coarse",
            AssocPath::Descriptor => "descriptor",
            AssocPath::DescriptorKlt => "descriptor_klt",
            AssocPath::DescriptorRefined => "descriptor_refined",
        }
    }
}

/// Longer side of the images of the coarse match, px: the frame's texture at a size where ORB
/// is fast (≈ 10 ms for both images here) and a shift of half the frame is a few hundred px.
pub const COARSE_MATCH_PX: f64 = 640.0;
/// ORB features per image of the coarse match.
pub const COARSE_FEATURES: i32 = 1500;
/// A 3×3 homography, rows.
type Homography = [[f64; 3]; 3];

/// The descriptor of a coarse rung.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CoarseKind {
    /// ORB, cross-checked Hamming matches.
    Orb,
    /// SIFT, L2 matches with Lowe's ratio test ([`SIFT_RATIO`]).
    Sift,
}

/// The coarse fallback's rungs (longer side px, features per image, descriptor): the coarse
/// match, then at twice its size with twice the features, tried only where the frame is at
/// least 1.25 times that size (texture the small image averaged away: bare soil, water,
/// thermal), then SIFT ([`FrontEndConfig::coarse_sift`]). Only pairs the fast path and the
/// rungs before both fail pay for a rung.
const COARSE_RUNGS: [(f64, i32, CoarseKind); 3] = [
    (COARSE_MATCH_PX, COARSE_FEATURES, CoarseKind::Orb),
    (2.0 * COARSE_MATCH_PX, 2 * COARSE_FEATURES, CoarseKind::Orb),
    (SIFT_RUNG_PX, SIFT_RUNG_FEATURES, CoarseKind::Sift),
];
/// Longer side of the SIFT rung's images, px (a frame below it at its own size).
pub const SIFT_RUNG_PX: f64 = 2.0 * COARSE_MATCH_PX;
/// SIFT features per image of the SIFT rung.
pub const SIFT_RUNG_FEATURES: i32 = 4000;
/// Lowe's ratio for the SIFT rung's matches (his paper's 0.8).
pub const SIFT_RATIO: f32 = 0.8;
/// Inliers a coarse match needs, whatever the configured `min_inliers`: its RANSAC (3 px at
/// 640 px, 5000 hypotheses, up to 4000 matches) must not take a chance consensus for a motion.
/// With wrong matches spread over a 640×360 image a hypothesis collects each within 3 px with
/// p = π·3²/(640·360) ≈ 1.2·10⁻⁴, so ≈ 0.2 of 1500 beyond its 4; at least 8 beyond them
/// (Poisson, ≈ 3·10⁻¹¹ per hypothesis) over 5000 hypotheses is below 10⁻⁶.
pub const COARSE_MIN_INLIERS: usize = 12;
/// RANSAC threshold of the coarse match, px at [`COARSE_MATCH_PX`] (the prior only has to put
/// KLT within its pyramid's reach).
pub const COARSE_RANSAC_PX: f64 = 3.0;
/// RANSAC iterations of the coarse match: enough for 20 % inliers at 0.999 confidence
/// (log(0.001) / log(1 − 0.2⁴) ≈ 4300).
pub const COARSE_RANSAC_ITERS: i32 = 5000;
/// Passes of KLT from the pair's own consensus after the pass from the motion prior, at most
/// (each only while the consensus lands more than `klt_retrack_px` from the last start). On the
/// degraded square (docs/real-imagery.md) one pass took the 12-flight NEES from 23.1 to 6.7, two
/// to 5.0, four did no better than two on the worst seed.
pub const KLT_RETRACKS: usize = 2;

/// Sums of grey levels of samples at the same ground in two frames (earlier `p`, later `c`).
#[derive(Clone, Copy, Debug, Default)]
struct GreyMoments {
    k: usize,
    sp: f64,
    sc: f64,
    spp: f64,
    scc: f64,
}

/// The gain and offset that take the earlier frame's samples to the later one's, the later
/// mean less the earlier, and the earlier samples' spread (standard deviation).
#[derive(Clone, Copy, Debug)]
struct GreyFit {
    gain: f64,
    offset: f64,
    mean_change: f64,
    spread: f64,
}

impl GreyMoments {
    fn add(&mut self, p: f64, c: f64) {
        self.k += 1;
        self.sp += p;
        self.sc += c;
        self.spp += p * p;
        self.scc += c * c;
    }
    fn merged(self, o: &GreyMoments) -> GreyMoments {
        GreyMoments {
            k: self.k + o.k,
            sp: self.sp + o.sp,
            sc: self.sc + o.sc,
            spp: self.spp + o.spp,
            scc: self.scc + o.scc,
        }
    }
    /// Means and spreads matched; `None` without samples or where either spread is under
    /// half a grey level (no texture to compare).
    fn fit(&self) -> Option<GreyFit> {
        let k = self.k as f64;
        let (mp, mc) = (self.sp / k, self.sc / k);
        let (vp, vc) = (self.spp / k - mp * mp, self.scc / k - mc * mc);
        (self.k > 0 && vp > 0.25 && vc > 0.25).then(|| {
            let gain = (vc / vp).sqrt();
            GreyFit {
                gain,
                offset: mc - gain * mp,
                mean_change: mc - mp,
                spread: vp.sqrt(),
            }
        })
    }
}

/// The grey-level match before KLT ([`FrontEndConfig::klt_gain`]) samples a grid of this many
/// points a side over the earlier frame, on the smallest pyramid level at least
/// [`GAIN_LEVEL_PX`] on its longer side (480 px of a 1080p frame).
const GAIN_GRID: i32 = 32;
/// Longer side of the pyramid level the grey levels are sampled on, px: a few pixels of the
/// prior's error are a fraction of a pixel there, and 1 024 samples cost nothing.
const GAIN_LEVEL_PX: i32 = 320;
/// Fewer samples than this in both frames' overlap (unsaturated in both): no grey-level match.
const GAIN_MIN_SAMPLES: usize = 64;
/// A gain within this of 1 and a mean moved by less than [`GAIN_NEGLIGIBLE_SPREAD`] of the
/// earlier frame's spread: the frames are left as they are. A steady exposure gives up to
/// ≈ 5 % on dim, noisy frames (sunset, 20 dB: a spread of 5 grey levels, the two sample sets'
/// own noise), and re-quantising such a frame to 8 bits costs more than KLT loses to a change
/// that small. A larger change is taken only where the overlap's four quarters agree on it
/// better than it differs from none (the same frames read 0.89 and 1.13 from a descriptor
/// match's homography, the quarters scattering as far).
const GAIN_NEGLIGIBLE: f64 = 0.10;
const GAIN_NEGLIGIBLE_SPREAD: f64 = 0.5;
/// A gain outside 1/4–4 is not an exposure change between two frames of one camera (a frame
/// gone dark or white is the image checks' to refuse): the frames are left as they are.
const GAIN_MAX: f64 = 4.0;
/// RANSAC iterations of a second try when a pair's homography failed with the configured
/// count (the thesis's 100 suffices above ~50 % inliers): the same 20 % inliers at 0.999 as the
/// coarse match. Only failing pairs pay for it.
pub const RETRY_RANSAC_ITERS: i32 = COARSE_RANSAC_ITERS;

impl FrontEnd {
    /// # Errors
    /// Invalid settings or OpenCV construction errors.
    pub fn new(cfg: FrontEndConfig, undistort: Option<Undistort>) -> Result<Self, FrontEndError> {
        if !(cfg.detect_scale >= 0.0 && cfg.detect_scale <= 1.0)
            || (cfg.detect_scale == 0.0 && cfg.auto_detect_px < 32)
        {
            return Err(FrontEndError::Setting {
                key: "frontend.detect_scale",
                msg: format!(
                    "must be in (0, 1], or 0 (auto) with auto_detect_px ≥ 32; got {} / {}",
                    cfg.detect_scale, cfg.auto_detect_px
                ),
            });
        }
        if cfg.max_features < 4 || cfg.grid_cols == 0 || cfg.grid_rows == 0 {
            return Err(FrontEndError::Setting {
                key: "frontend.max_features",
                msg: "need max_features ≥ 4 and a grid of at least 1×1".into(),
            });
        }
        if !(0.0..=1.0).contains(&cfg.replenish_below) {
            return Err(FrontEndError::Setting {
                key: "frontend.replenish_below",
                msg: format!("must be in [0, 1]; got {}", cfg.replenish_below),
            });
        }
        if cfg.ransac_threshold_px <= 0.0 || cfg.ransac_max_iters <= 0 {
            return Err(FrontEndError::Setting {
                key: "frontend.ransac_threshold_px",
                msg: "RANSAC threshold and iterations must be positive".into(),
            });
        }
        let assoc = cfg.effective_association();
        let params = DetectorParams {
            candidates: (cfg.max_features * 4) as i32,
            min_distance_px: cfg.min_distance_px,
        };
        let detector = create_detector(cfg.detector, &params)?;
        let (describer, matcher) = if assoc == Association::Descriptor {
            let cross = cfg.cross_check && cfg.ratio_test <= 0.0;
            (
                Some(create_describer(cfg.detector, &params)?),
                Some(BFMatcher::create(cfg.detector.norm(), cross)?),
            )
        } else {
            (None, None)
        };
        let undistort = match undistort {
            Some(u) if u.dist.iter().any(|d| *d != 0.0) => {
                let k = super::solvers::mat_of(&u.k)?;
                let d = Mat::from_slice(&u.dist)?.try_clone()?;
                Some((k, d))
            }
            _ => None,
        };
        let cap = cfg.max_features.max(16);
        Ok(Self {
            assoc,
            detector,
            describer,
            matcher,
            undistort,
            custom: None,
            bucketing: Bucketing::default(),
            prev: FrameBuf::default(),
            cur: FrameBuf::default(),
            has_prev: false,
            next_index: 0,
            prev_index: 0,
            stages: StageTimes::default(),
            anchor: FrameBuf::default(),
            anchor_index: None,
            anchor_failed: 0,
            anchor_prior: None,
            last_good: None,
            raw_kps: Vector::new(),
            raw_pts: Vector::new(),
            quality: Vec::new(),
            corners: CornerFinder::default(),
            cands: Vec::new(),
            matches: Vector::new(),
            knn: Vector::new(),
            src: Vector::with_capacity(cap),
            dst: Vector::with_capacity(cap),
            back: Vector::with_capacity(cap),
            src_u: Vector::with_capacity(cap),
            dst_u: Vector::with_capacity(cap),
            status: Vector::new(),
            status_back: Vector::new(),
            err: Vector::new(),
            mask: Mat::default(),
            pre: Mat::default(),
            tmp: Mat::default(),
            tmp2: Mat::default(),
            small: Mat::default(),
            small_ready: false,
            occupied: Vec::new(),
            kept_pts: Vector::with_capacity(cap),
            clahe: None,
            prior: None,
            last_h: None,
            path: AssocPath::None,
            coarse: Default::default(),
            coarse_src: Vector::new(),
            coarse_dst: Vector::new(),
            retrack_src: Vector::with_capacity(cap),
            retrack_dst: Vector::with_capacity(cap),
            retrack_mask: Mat::default(),
            retracks: 0,
            gain_img: Mat::default(),
            gain_pyr: KltPyramid::default(),
            gain_matched: 0,
            path_counts: [0; AssocPath::ALL.len()],
            phase: PhaseAligner::default(),
            prior_measured: false,
            obs: PairObservation::with_capacity(cap),
            obs_backup: PairObservation::with_capacity(cap),
            cfg,
        })
    }

    pub fn config(&self) -> &FrontEndConfig {
        &self.cfg
    }
    pub fn association(&self) -> Association {
        self.assoc
    }
    /// Installs a custom preprocessing step (runs before gray conversion).
    pub fn set_preprocess(&mut self, p: Box<dyn Preprocess>) {
        self.custom = Some(p);
    }
    /// A homography (earlier px → later px) predicting the next pair's image motion, e.g. the
    /// IMU's rotation homography ([`crate::core::geometry::rotation_homography`]). KLT starts
    /// from it, so large attitude changes stay within reach of a small window. Used for the next
    /// pushed frame only.
    pub fn set_motion_prior(&mut self, h: Option<[[f64; 3]; 3]>) {
        self.prior = h;
    }
    /// The motion prior from the anchor (the last good keyframe, while a gap is open) to the
    /// next frame.
    pub fn set_anchor_prior(&mut self, h: Option<[[f64; 3]; 3]>) {
        self.anchor_prior = h;
    }
    /// The index of the last good keyframe the next frame is also tried against, while a gap
    /// is open.
    pub fn anchor_index(&self) -> Option<u64> {
        self.anchor_index
    }
    /// Where the last frame's time went.
    pub fn last_stages(&self) -> StageTimes {
        self.stages
    }
    /// KLT passes run again from a pair's own consensus (the prior's error leaking into the
    /// tracks, [`FrontEndConfig::klt_retrack_px`]) since the front end was made.
    pub fn retracks(&self) -> u64 {
        self.retracks
    }

    /// Motion priors whose translation phase correlation corrected, and correlations refused
    /// (a weak peak or a large offset: the prior kept), since the front end was made
    /// ([`FrontEndConfig::klt_prior_phase`]).
    pub fn phase_corrections(&self) -> (u64, u64) {
        (self.phase.corrected, self.phase.refused)
    }

    /// KLT passes whose earlier frame's grey levels were matched to the later one's (an
    /// exposure change between them, [`FrontEndConfig::klt_gain`]) since the front end was made.
    pub fn gain_matches(&self) -> u64 {
        self.gain_matched
    }

    /// How the last pair's correspondences were found.
    pub fn last_path(&self) -> AssocPath {
        self.path
    }

    /// How many measured pairs took each path since the front end was made (paths no pair
    /// took left out), in [`AssocPath::ALL`] order.
    pub fn path_counts(&self) -> Vec<(AssocPath, u64)> {
        AssocPath::ALL
            .iter()
            .zip(self.path_counts)
            .filter(|(_, n)| *n > 0)
            .map(|(p, n)| (*p, n))
            .collect()
    }

    /// The tentative correspondences of the last pair (earlier px, later px), before RANSAC and
    /// before undistortion: for other geometric models (essential matrix).
    pub fn correspondences(&self) -> (&Vector<Point2f>, &Vector<Point2f>) {
        (&self.src, &self.dst)
    }

    /// The tentative correspondences of the last pair as the models see them: undistorted when
    /// the front end has a distortion model (computed by the fit stage), else as detected.
    pub fn undistorted_correspondences(&self) -> (&Vector<Point2f>, &Vector<Point2f>) {
        if self.undistort.is_some() && self.src_u.len() == self.src.len() {
            (&self.src_u, &self.dst_u)
        } else {
            (&self.src, &self.dst)
        }
    }

    /// The last measured pair.
    pub fn observation(&self) -> &PairObservation {
        &self.obs
    }
    /// Forgets the earlier frame (the next frame starts a new chain).
    pub fn reset(&mut self) {
        self.has_prev = false;
        self.last_h = None;
        self.anchor_index = None;
        self.last_good = None;
    }
    /// Features of the most recent usable frame.
    pub fn features_in_last_frame(&self) -> usize {
        self.prev.pts.len()
    }

    /// Runs the whole pipeline on the next frame.
    ///
    /// # Errors
    /// OpenCV failures only; image problems are a [`FrameOutcome::NoEstimate`].
    pub fn push_frame(&mut self, img: &Mat) -> Result<FrameOutcome, FrontEndError> {
        let index = self.next_index;
        self.next_index += 1;
        let prev_index = self.has_prev.then_some(self.prev_index);
        self.path = AssocPath::None;
        self.stages = StageTimes::default();
        // a measured homography left by the last frame's fallbacks (one that never reached
        // KLT) does not make this frame's prediction a measurement
        self.prior_measured = false;
        let ms = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e3;
        let t0 = std::time::Instant::now();
        let loaded = self.load(img)?;
        self.stages.load_ms = ms(t0);
        if let Err(reason) = loaded {
            return Ok(FrameOutcome::NoEstimate {
                prev_index,
                cur_index: index,
                reason,
                usable: false,
            });
        }
        if self.has_prev && self.prev.gray.size()? != self.cur.gray.size()? {
            self.has_prev = false;
            self.last_h = None;
            self.detect_cur()?;
            self.commit(index);
            return Ok(FrameOutcome::NoEstimate {
                prev_index,
                cur_index: index,
                reason: NoEstimate::SizeMismatch,
                usable: true,
            });
        }
        let descriptor = self.assoc == Association::Descriptor;
        if descriptor || !self.has_prev {
            let t = std::time::Instant::now();
            self.detect_cur()?;
            self.stages.detect_ms += ms(t);
        }
        let t_assoc = std::time::Instant::now();
        if self.prior.is_none() {
            // no prior from the caller: the image moves as it did in the last pair
            self.prior = self.last_h;
        }
        let outcome = if let Some(p) = prev_index {
            let mut r = self.measure(descriptor)?;
            let mut from = p;
            if let (Err(_), Some(a)) = (r, self.anchor_index) {
                // a gap: the same frame against the last good keyframe, from its own prior
                std::mem::swap(&mut self.prev, &mut self.anchor);
                std::mem::swap(&mut self.prior, &mut self.anchor_prior);
                let again = self.measure(descriptor)?;
                if again.is_ok() {
                    // bridged: the frames of the gap are dropped (the anchor with them, below)
                    r = again;
                    from = a;
                } else {
                    std::mem::swap(&mut self.prev, &mut self.anchor);
                    std::mem::swap(&mut self.prior, &mut self.anchor_prior);
                }
            }
            match r {
                Ok(()) => {
                    self.anchor_index = None;
                    self.path_counts[self.path.index()] += 1;
                    FrameOutcome::Pair {
                        prev_index: from,
                        cur_index: index,
                    }
                }
                Err(reason) => {
                    self.keep_anchor(p);
                    FrameOutcome::NoEstimate {
                        prev_index,
                        cur_index: index,
                        reason,
                        usable: true,
                    }
                }
            }
        } else {
            FrameOutcome::First { index }
        };
        self.stages.associate_ms = ms(t_assoc);
        let tracked = matches!(outcome, FrameOutcome::Pair { .. })
            && matches!(self.path, AssocPath::Klt | AssocPath::KltCoarse);
        // a bridged pair spans the gap: not one frame's motion
        let one_frame =
            matches!(outcome, FrameOutcome::Pair { prev_index: f, .. } if Some(f) == prev_index);
        self.last_h = (tracked && one_frame).then_some(self.obs.homography);
        if !descriptor && prev_index.is_some() {
            // track and replenish: the pair's inlier tracks carry on; detection only when they
            // run low (or the pair failed, or its correspondences were not tracks)
            let keep = tracked && self.cfg.replenish_below > 0.0;
            let kept = if keep { self.keep_tracks()? } else { 0 };
            // never fewer than a pair needs
            let floor = (self.cfg.replenish_below * self.cfg.max_features as f64)
                .max(self.cfg.min_features as f64)
                .max(self.cfg.min_inliers as f64);
            let low = (kept as f64) < floor;
            if kept == 0 || low {
                let t = std::time::Instant::now();
                self.detect(kept > 0)?;
                self.stages.detect_ms += ms(t);
            }
        }
        if self.cur.pts.len() < self.cfg.min_features {
            // a frame with too few features cannot start the next pair: keep the earlier one
            if let FrameOutcome::First { index } = outcome {
                return Ok(FrameOutcome::NoEstimate {
                    prev_index: None,
                    cur_index: index,
                    reason: NoEstimate::TooFewFeatures,
                    usable: false,
                });
            }
        }
        if matches!(
            outcome,
            FrameOutcome::Pair { .. } | FrameOutcome::First { .. }
        ) {
            self.last_good = Some(index);
        }
        self.commit(index);
        Ok(outcome)
    }

    /// Association and fit of the current frame with the earlier one, with the coarse fallback
    /// (sets [`Self::last_path`]).
    fn measure(&mut self, descriptor: bool) -> Result<Result<(), NoEstimate>, FrontEndError> {
        // a descriptor match does not read the motion prior: taken here, as KLT takes it, so
        // that only this pair's prior seeds its KLT fallback (never a stale one)
        let descriptor_prior = if descriptor { self.prior.take() } else { None };
        let mut r = self.associate()?.and(self.fit()?);
        self.path = if descriptor {
            AssocPath::Descriptor
        } else {
            AssocPath::Klt
        };
        if descriptor && r.is_ok() && self.cfg.descriptor_refine {
            // refined: KLT at full resolution from the match's own homography; the pair
            // succeeds either way (a failed refinement leaves the match as it was)
            let h = self.obs.homography;
            let _refined = self.klt_from(Some(h), AssocPath::DescriptorRefined)?;
        }
        let retry = matches!(
            r,
            Err(NoEstimate::TooFewMatches
                | NoEstimate::TooFewInliers
                | NoEstimate::DegenerateHomography)
        );
        if retry && descriptor && self.cfg.coarse_fallback && descriptor_prior.is_some() {
            // a descriptor pair that failed (too few distinct matches on dim, noisy or
            // repetitive texture): its keypoints tracked by KLT from the motion prior, as the
            // KLT path would; a failure leaves the descriptor matches as the pair's
            let again = self.klt_from(descriptor_prior, AssocPath::DescriptorKlt)?;
            if again.is_ok() {
                return Ok(again);
            }
        }
        if retry && self.cfg.coarse_fallback {
            // the fallback: KLT again from a coarse match of the two images, at the coarse size
            // and, on a frame large enough, once more at twice it (texture the small image
            // lost: low-contrast fields, water, thermal)
            let long = f64::from(self.cur.gray.cols().max(self.cur.gray.rows()));
            for (rung, &(px, _, kind)) in COARSE_RUNGS.iter().enumerate() {
                let skip = match kind {
                    CoarseKind::Orb => {
                        px > COARSE_MATCH_PX && (!self.cfg.coarse_fine || long < px * 1.25)
                    }
                    CoarseKind::Sift => !self.cfg.coarse_sift,
                };
                if skip {
                    continue;
                }
                if let Some(own) = self.coarse_attempt(rung)? {
                    r = own;
                    if r.is_ok() {
                        break;
                    }
                }
            }
        }
        Ok(r)
    }

    /// A descriptor pair's keypoints tracked by KLT from `prior` (the two frames' pyramids
    /// built for it) and fitted. On success that fit is the pair's and `path` its path; on
    /// failure the pair's correspondences, observation and path are as they were.
    fn klt_from(
        &mut self,
        prior: Option<Homography>,
        path: AssocPath,
    ) -> Result<Result<(), NoEstimate>, FrontEndError> {
        self.ensure_pyramids()?;
        self.prior = prior;
        self.prior_measured = path == AssocPath::DescriptorRefined;
        std::mem::swap(&mut self.src, &mut self.coarse_src);
        std::mem::swap(&mut self.dst, &mut self.coarse_dst);
        self.obs_backup.clone_from(&self.obs);
        let again = self.associate_with(Association::Klt)?.and(self.fit()?);
        if again.is_ok() {
            self.path = path;
        } else {
            std::mem::swap(&mut self.src, &mut self.coarse_src);
            std::mem::swap(&mut self.dst, &mut self.coarse_dst);
            std::mem::swap(&mut self.obs, &mut self.obs_backup);
        }
        Ok(again)
    }

    /// Rung `rung` of the coarse fallback: the images matched as [`Self::coarse_prior`] does,
    /// then (not for descriptor pairs) KLT from that homography (`klt_coarse`) or else the coarse
    /// match's own correspondences (`coarse`), fitted with the RANSAC threshold scaled to their
    /// precision (a coarse pixel is 1/s full-size pixels). `None` when the coarse match itself
    /// finds nothing.
    fn coarse_attempt(
        &mut self,
        rung: usize,
    ) -> Result<Option<Result<(), NoEstimate>>, FrontEndError> {
        let Some((h, s)) = self.coarse_prior(rung)? else {
            return Ok(None);
        };
        if self.assoc != Association::Descriptor {
            // KLT takes the prior (a descriptor pair does not read it: set, it would stay
            // behind as the next pair's)
            self.prior = Some(h);
            self.prior_measured = true;
            let again = self.associate()?.and(self.fit()?);
            if again.is_ok() {
                self.path = AssocPath::KltCoarse;
                return Ok(Some(again));
            }
        }
        // KLT's square window cannot follow a large turn: the coarse match's own
        // correspondences, measured like any other
        std::mem::swap(&mut self.src, &mut self.coarse_src);
        std::mem::swap(&mut self.dst, &mut self.coarse_dst);
        self.obs.matches = self.src.len();
        let own = self.fit_scaled(self.cfg.ransac_threshold_px / s)?;
        if own.is_ok() {
            self.path = AssocPath::Coarse;
        } else {
            // the tracks stay the pair's tentative correspondences (the forward pipeline reads
            // them when the homography fails), not the coarse matches
            std::mem::swap(&mut self.src, &mut self.coarse_src);
            std::mem::swap(&mut self.dst, &mut self.coarse_dst);
            self.obs.matches = self.src.len();
        }
        Ok(Some(own))
    }

    /// A pair from `prev_index` failed: its earlier frame stays the anchor (the last good
    /// keyframe) the next frames are also tried against, for up to `gap_frames` failures.
    fn keep_anchor(&mut self, prev_index: u64) {
        if self.anchor_index.is_some() {
            self.anchor_failed += 1;
            if self.anchor_failed > self.cfg.gap_frames {
                self.anchor_index = None;
            }
        } else if self.cfg.gap_frames > 0 && self.last_good == Some(prev_index) {
            // the earlier frame's buffers move to the anchor; the commit that follows makes the
            // current frame the next pair's earlier one
            std::mem::swap(&mut self.prev, &mut self.anchor);
            self.anchor_index = Some(prev_index);
            self.anchor_failed = 1;
        }
    }

    /// Stage 1: preprocessing, gray conversion and image checks into the current frame.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn load(&mut self, img: &Mat) -> Result<Result<(), NoEstimate>, FrontEndError> {
        // the buffer takes a new frame: the last one's coarse features are not its
        self.cur.coarse = Default::default();
        let c = self.cfg.checks;
        if img.empty() || img.cols() < c.min_size_px || img.rows() < c.min_size_px {
            return Ok(Err(NoEstimate::TooSmall));
        }
        if img.depth() != cvcore::CV_8U {
            return Err(FrontEndError::Setting {
                key: "image",
                msg: format!("8-bit images expected, got OpenCV depth {}", img.depth()),
            });
        }
        // a gray frame tracked by KLT is copied once, not twice: the pyramid's base level (its
        // own padded copy) is the frame's gray image
        let direct = self.custom.is_none() && img.channels() == 1 && self.assoc == Association::Klt;
        if let Some(p) = self.custom.as_mut() {
            let t = std::time::Instant::now();
            p.apply(img, &mut self.pre)?;
            self.stages.preprocess_ms = t.elapsed().as_secs_f64() * 1e3;
            if self.cur.gray.is_submatrix() {
                self.cur.gray = Mat::default();
            }
            to_gray(&self.pre, &mut self.cur.gray)?;
        } else if !direct {
            if self.cur.gray.is_submatrix() {
                // the base level of an earlier direct load: a frame of its own, not a view
                self.cur.gray = Mat::default();
            }
            to_gray(img, &mut self.cur.gray)?;
        }
        self.small_ready = false;
        self.cur.pyr_ready = self.assoc == Association::Klt;
        if self.assoc == Association::Klt {
            klt_pyramid(
                &self.cfg,
                if direct { img } else { &self.cur.gray },
                &mut self.cur.klt,
            )?;
            if direct {
                self.cur.gray = self.cur.klt.image(0)?;
            }
        }
        let mut mean = Vector::<f64>::new();
        let mut std = Vector::<f64>::new();
        // the checks look at the image about as detection sees it: the pyramid's level nearest
        // the detection scale from above (no resize on a frame that needs no detection), or the
        // detection image itself
        let level = self.check_level();
        if let Some(l) = level {
            let img = self.cur.klt.image(l)?;
            cvcore::mean_std_dev(&img, &mut mean, &mut std, &cvcore::no_array())?;
        } else {
            self.ensure_small()?;
            cvcore::mean_std_dev(&self.small, &mut mean, &mut std, &cvcore::no_array())?;
        }
        let (m, s) = (mean.get(0)?, std.get(0)?);
        if m <= c.dark_mean_max {
            return Ok(Err(NoEstimate::Dark));
        }
        if m >= c.saturated_mean_min {
            return Ok(Err(NoEstimate::Saturated));
        }
        if s <= c.featureless_std_max {
            return Ok(Err(NoEstimate::Featureless));
        }
        Ok(Ok(()))
    }

    /// The KLT pyramid level the image checks use: the smallest level at least as large as
    /// the detection image (`None` without a pyramid).
    fn check_level(&self) -> Option<usize> {
        if self.assoc != Association::Klt {
            return None;
        }
        let s = self.scale_for(&self.cur.gray);
        let mut l = 0usize;
        while (l + 1) as i32 <= self.cfg.klt_levels
            && l + 1 < self.cur.klt.len()
            && 0.5f64.powi((l + 1) as i32) >= s
        {
            l += 1;
        }
        Some(l)
    }

    /// Detection scale for an image.
    fn scale_for(&self, img: &Mat) -> f64 {
        if self.cfg.detect_scale > 0.0 {
            return self.cfg.detect_scale;
        }
        let long = img.cols().max(img.rows()).max(1);
        (f64::from(self.cfg.auto_detect_px) / f64::from(long)).min(1.0)
    }

    /// Stage 2: detection (and descriptors when matching) on the current frame.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn detect_cur(&mut self) -> Result<(), FrontEndError> {
        self.detect(false)
    }

    /// The current frame at detection scale in `small` (once per frame).
    fn ensure_small(&mut self) -> Result<f64, FrontEndError> {
        let s = self.scale_for(&self.cur.gray);
        if !self.small_ready {
            if s < 1.0 {
                imgproc::resize(
                    &self.cur.gray,
                    &mut self.small,
                    Size::new(0, 0),
                    s,
                    s,
                    imgproc::INTER_AREA,
                )?;
            } else {
                self.cur.gray.copy_to(&mut self.small)?;
            }
            self.small_ready = true;
        }
        Ok(s)
    }

    /// Detection on the current frame. With `keep`, the tracks already in `cur.pts` stay and
    /// count toward their cells' shares; new corners closer than the corner spacing to one of
    /// them are not taken (replenishing).
    fn detect(&mut self, keep: bool) -> Result<(), FrontEndError> {
        self.stages.detected = true;
        let s = self.ensure_small()?;
        if !keep {
            self.cur.pts.clear();
        }
        // contrast normalisation for detection only: tracking keeps the raw gray levels, whose
        // brightness constancy CLAHE's image-fixed tiles would break
        let pre = match self.cfg.preprocess {
            PreprocessKind::Auto if self.cfg.detector.is_gftt() => PreprocessKind::None,
            PreprocessKind::Auto => PreprocessKind::Clahe,
            p => p,
        };
        apply_builtin(pre, &mut self.clahe, &mut self.small, &mut self.tmp)?;
        let img = &self.small;
        let (w, h) = (img.cols() as f32, img.rows() as f32);
        let inv = (1.0 / s) as f32;
        self.cands.clear();
        if self.describer.is_none() {
            // features for tracking only: plain points, kept tracks first (response +∞, so
            // every one of them is selected and counts toward its cell's share)
            let sf = s as f32;
            let cell = self.cfg.min_distance_px.max(1.0) as f32;
            let gc = (w / cell) as usize + 1;
            let gr = (h / cell) as usize + 1;
            self.occupied.clear();
            self.occupied.resize(gc * gr, false);
            let at = |x: f32, y: f32| {
                let c = ((x / cell).max(0.0) as usize).min(gc - 1);
                let r = ((y / cell).max(0.0) as usize).min(gr - 1);
                (c, r)
            };
            self.kept_pts.clear();
            for p in self.cur.pts.iter() {
                let (x, y) = (p.x * sf, p.y * sf);
                let (c, r) = at(x, y);
                if self.occupied[r * gc + c] {
                    // two tracks that converged on one corner: the first stays
                    continue;
                }
                self.occupied[r * gc + c] = true;
                self.cands.push(Candidate {
                    x,
                    y,
                    response: f32::INFINITY,
                });
                self.kept_pts.push(p);
            }
            let kept = self.cands.len();
            let near = |occ: &[bool], x: f32, y: f32| {
                let (c, r) = at(x, y);
                (r.saturating_sub(1)..=(r + 1).min(gr - 1)).any(|rr| {
                    (c.saturating_sub(1)..=(c + 1).min(gc - 1)).any(|cc| occ[rr * gc + cc])
                })
            };
            if self.cfg.detector.is_gftt() {
                let p = CornerParams {
                    max_corners: self.cfg.max_features * 4,
                    quality: 0.01,
                    min_distance_px: self.cfg.min_distance_px,
                    block_size: 3,
                    gradient_size: 3,
                    harris: self.cfg.detector == DetectorKind::Harris,
                    harris_k: 0.04,
                };
                self.corners
                    .find(img, &p, &mut self.raw_pts, &mut self.quality)?;
                for (p, &q) in self.raw_pts.iter().zip(&self.quality) {
                    if kept > 0 && near(&self.occupied, p.x, p.y) {
                        continue;
                    }
                    self.cands.push(Candidate {
                        x: p.x,
                        y: p.y,
                        response: q,
                    });
                }
            } else {
                self.detector
                    .detect(img, &mut self.raw_kps, &cvcore::no_array())?;
                for kp in self.raw_kps.iter() {
                    let p = kp.pt();
                    if kept > 0 && near(&self.occupied, p.x, p.y) {
                        continue;
                    }
                    self.cands.push(Candidate {
                        x: p.x,
                        y: p.y,
                        response: kp.response(),
                    });
                }
            }
            select_candidates(&mut self.bucketing, &mut self.cands, &self.cfg, w, h);
            // the kept tracks are read back from `cur.pts` (full-resolution positions), the new
            // corners from the detection image
            self.raw_pts.clear();
            for &i in &self.bucketing.selected {
                let p = if i < kept {
                    self.kept_pts.get(i)?
                } else {
                    let c = self.cands[i];
                    unscale_point(Point2f::new(c.x, c.y), inv)
                };
                self.raw_pts.push(p);
            }
            std::mem::swap(&mut self.cur.pts, &mut self.raw_pts);
            self.cur.kps.clear();
            return Ok(());
        }
        self.detector
            .detect(img, &mut self.raw_kps, &cvcore::no_array())?;
        for kp in self.raw_kps.iter() {
            let p = kp.pt();
            self.cands.push(Candidate {
                x: p.x,
                y: p.y,
                response: kp.response(),
            });
        }
        select_candidates(&mut self.bucketing, &mut self.cands, &self.cfg, w, h);
        self.cur.kps.clear();
        for &i in &self.bucketing.selected {
            self.cur.kps.push(self.raw_kps.get(i)?);
        }
        if let Some(d) = self.describer.as_mut() {
            d.compute(img, &mut self.cur.kps, &mut self.cur.desc)?;
        }
        scale_keypoints(&mut self.cur.kps, inv)?;
        KeyPoint::convert(&self.cur.kps, &mut self.cur.pts, &Vector::new())?;
        Ok(())
    }

    /// The last pair's inlier tracks (their positions in the current frame; every checked
    /// track with `keep_homography_outliers`) become the current frame's features; returns how
    /// many.
    fn keep_tracks(&mut self) -> Result<usize, FrontEndError> {
        self.cur.pts.clear();
        if self.cfg.keep_homography_outliers {
            for q in self.dst.iter() {
                self.cur.pts.push(q);
            }
            return Ok(self.cur.pts.len());
        }
        if self.mask.rows() as usize != self.dst.len() {
            return Ok(0);
        }
        for i in 0..self.dst.len() {
            if *self.mask.at::<u8>(i as i32)? != 0 {
                self.cur.pts.push(self.dst.get(i)?);
            }
        }
        Ok(self.cur.pts.len())
    }

    /// The earlier frame's motion into the current one from a coarse, rotation-invariant match:
    /// rung `rung` of [`COARSE_RUNGS`]: ORB or SIFT on both images scaled so their longer side
    /// is the rung's px, cross-checked Hamming matches (SIFT: L2 with the ratio test), a RANSAC
    /// homography, scaled to the full image, with the scale s (coarse px per full-size px).
    /// `None` when it finds too few inliers (fewer than [`COARSE_MIN_INLIERS`]) or a degenerate
    /// homography.
    ///
    /// # Errors
    /// OpenCV failures.
    fn coarse_prior(&mut self, rung: usize) -> Result<Option<(Homography, f64)>, FrontEndError> {
        let Some(&(px, features, kind)) = COARSE_RUNGS.get(rung) else {
            return Ok(None);
        };
        let (w, h) = (self.cur.gray.cols(), self.cur.gray.rows());
        let long = w.max(h);
        if long < 64 {
            return Ok(None);
        }
        let s = (px / f64::from(long)).min(1.0);
        let Some(slot) = self.coarse.get_mut(rung) else {
            return Ok(None);
        };
        if slot.is_none() {
            *slot = Some(match kind {
                CoarseKind::Orb => opencv::features2d::ORB::create(
                    features,
                    1.2,
                    8,
                    31,
                    0,
                    2,
                    opencv::features2d::ORB_ScoreType::HARRIS_SCORE,
                    31,
                    10,
                )?
                .into(),
                // the front end's own SIFT settings (a low contrast threshold)
                CoarseKind::Sift => {
                    opencv::features2d::SIFT::create(features, 3, 0.01, 10.0, 1.6)?.into()
                }
            });
        }
        let Some(detector) = slot.as_mut() else {
            return Ok(None);
        };
        for buf in [&mut self.prev, &mut self.cur] {
            let Some(cached) = buf.coarse.get_mut(rung) else {
                return Ok(None);
            };
            if cached.is_some() {
                continue;
            }
            imgproc::resize(
                &buf.gray,
                &mut self.tmp,
                Size::new(0, 0),
                s,
                s,
                imgproc::INTER_AREA,
            )?;
            // the contrast stretched to the full range, so the detector's fixed threshold finds
            // corners on low-contrast ground (haze, thermal, bare soil) as on a bright field
            // (CLAHE instead: Seneca 133 of 151 pairs, against 138 stretched and 137 raw)
            stretch_contrast(&self.tmp, &mut self.tmp2)?;
            std::mem::swap(&mut self.tmp, &mut self.tmp2);
            let (mut kps, mut desc) = (Vector::new(), Mat::default());
            detector.detect_and_compute(
                &self.tmp,
                &cvcore::no_array(),
                &mut kps,
                &mut desc,
                false,
            )?;
            *cached = Some((kps, desc));
        }
        let (Some(Some((ka, da))), Some(Some((kb, db)))) =
            (self.prev.coarse.get(rung), self.cur.coarse.get(rung))
        else {
            return Ok(None);
        };
        let kps = [ka, kb];
        let desc = [da, db];
        if desc[0].empty() || desc[1].empty() {
            return Ok(None);
        }
        let mut matches = Vector::<DMatch>::new();
        match kind {
            CoarseKind::Orb => {
                let matcher = BFMatcher::new(cvcore::NORM_HAMMING, true)?;
                matcher.train_match(desc[0], desc[1], &mut matches, &cvcore::no_array())?;
            }
            CoarseKind::Sift => {
                let matcher = BFMatcher::new(cvcore::NORM_L2, false)?;
                let mut knn = Vector::<Vector<DMatch>>::new();
                matcher.knn_train_match(
                    desc[0],
                    desc[1],
                    &mut knn,
                    2,
                    &cvcore::no_array(),
                    false,
                )?;
                for m in knn.iter() {
                    if m.len() == 2 {
                        let (a, b) = (m.get(0)?, m.get(1)?);
                        if a.distance < SIFT_RATIO * b.distance {
                            matches.push(a);
                        }
                    }
                }
            }
        }
        let min = COARSE_MIN_INLIERS;
        if matches.len() < min {
            return Ok(None);
        }
        let mut a = Vector::<Point2f>::new();
        let mut b = Vector::<Point2f>::new();
        for m in matches.iter() {
            a.push(kps[0].get(m.query_idx as usize)?.pt());
            b.push(kps[1].get(m.train_idx as usize)?.pt());
        }
        let mut mask = Mat::default();
        let hm = calib3d::find_homography_ext(
            &a,
            &b,
            calib3d::RANSAC,
            COARSE_RANSAC_PX,
            &mut mask,
            COARSE_RANSAC_ITERS,
            0.999,
        )?;
        if hm.empty() || hm.rows() != 3 || hm.cols() != 3 {
            return Ok(None);
        }
        self.coarse_src.clear();
        self.coarse_dst.clear();
        for i in 0..a.len() {
            if mask.at::<u8>(i as i32).is_ok_and(|v| *v != 0) {
                let (p, q) = (a.get(i)?, b.get(i)?);
                let k = (1.0 / s) as f32;
                self.coarse_src.push(Point2f::new(p.x * k, p.y * k));
                self.coarse_dst.push(Point2f::new(q.x * k, q.y * k));
            }
        }
        if self.coarse_src.len() < min {
            return Ok(None);
        }
        // full-image prior: S⁻¹ · H · S
        let mut out = [[0.0f64; 3]; 3];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                let f = match (r < 2, c < 2) {
                    (true, false) => 1.0 / s,
                    (false, true) => s,
                    _ => 1.0,
                };
                *v = *hm.at_2d::<f64>(r as i32, c as i32)? * f;
            }
        }
        let det = (out[0][0] * out[1][1] - out[0][1] * out[1][0]) / (out[2][2] * out[2][2]);
        if !out.iter().flatten().all(|v| v.is_finite()) || !(0.2..=5.0).contains(&det) {
            return Ok(None);
        }
        Ok(Some((out, s)))
    }

    /// Stage 3: correspondences from the earlier frame to the current one, into `src`/`dst`.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn associate(&mut self) -> Result<Result<(), NoEstimate>, FrontEndError> {
        self.associate_with(self.assoc)
    }

    /// [`Self::associate`] by `assoc` (KLT needs both frames' pyramids).
    fn associate_with(
        &mut self,
        assoc: Association,
    ) -> Result<Result<(), NoEstimate>, FrontEndError> {
        self.src.clear();
        self.dst.clear();
        self.obs.features_prev = self.prev.pts.len();
        if self.prev.pts.len() < self.cfg.min_features {
            return Ok(Err(NoEstimate::TooFewFeatures));
        }
        match assoc {
            Association::Klt | Association::Auto => self.track()?,
            Association::Descriptor => self.match_descriptors()?,
        }
        self.obs.matches = self.src.len();
        if self.src.len() < self.cfg.min_inliers.max(4) {
            return Ok(Err(NoEstimate::TooFewMatches));
        }
        Ok(Ok(()))
    }

    /// Both frames' KLT pyramids, built where they are not yet (descriptor frames).
    fn ensure_pyramids(&mut self) -> Result<(), FrontEndError> {
        for f in [&mut self.prev, &mut self.cur] {
            if !f.pyr_ready {
                klt_pyramid(&self.cfg, &f.gray, &mut f.klt)?;
                f.pyr_ready = true;
            }
        }
        Ok(())
    }

    fn track(&mut self) -> Result<(), FrontEndError> {
        let w = Size::new(self.cfg.klt_window_px, self.cfg.klt_window_px);
        let crit = TermCriteria::new(
            cvcore::TermCriteria_COUNT + cvcore::TermCriteria_EPS,
            30,
            0.01,
        )?;
        let mut prior = self.prior.take();
        let measured = std::mem::take(&mut self.prior_measured);
        // the prior's translation is known to a few pixels: measured between the two frames,
        // or corrected by their phase correlation
        let mut placed = measured && prior.is_some();
        if let (true, false, Some(h)) = (self.cfg.klt_prior_phase, measured, prior) {
            if let Some(c) = self.phase.refine(&self.prev.gray, &self.cur.gray, &h)? {
                prior = Some(c);
                placed = true;
            }
        }
        // only where the prior places the overlap: two regions a fifth of the frame apart
        // differ in their grey levels by more than an exposure step does (a warm roof in one)
        let mut mapped = false;
        if self.cfg.klt_gain && placed {
            if let Some((a, b)) = prior.map_or(Ok(None), |h| self.grey_level_match(&h))? {
                // this pass tracks from a mapped copy of the earlier frame's pyramid; the frame
                // itself stays as it was taken (a gap's anchor, the coarse rungs and the next
                // pass read it, so a mapping is never mapped again)
                self.prev
                    .klt
                    .image(0)?
                    .convert_to(&mut self.gain_img, -1, a, b)?;
                klt_pyramid(&self.cfg, &self.gain_img, &mut self.gain_pyr)?;
                std::mem::swap(&mut self.prev.klt, &mut self.gain_pyr);
                mapped = true;
                self.gain_matched += 1;
            }
        }
        let r = self.track_from(prior, w, crit);
        if mapped {
            std::mem::swap(&mut self.prev.klt, &mut self.gain_pyr);
        }
        r
    }

    /// KLT from `prior` (tracked again from the consensus while it moves), the backward check,
    /// the surviving tracks into `src`/`dst`.
    fn track_from(
        &mut self,
        prior: Option<Homography>,
        w: Size,
        crit: TermCriteria,
    ) -> Result<(), FrontEndError> {
        self.klt_forward(prior.as_ref(), w, crit)?;
        // from a prior, tracked again from the tracks' own consensus while it lands away from
        // where the last pass started (each pass leaks only the last start's error)
        let mut seed = prior;
        for _ in 0..KLT_RETRACKS {
            let Some(h0) = seed else { break };
            seed = self.consensus_away_from(&h0)?;
            if let Some(h1) = seed {
                self.klt_forward(Some(&h1), w, crit)?;
                self.retracks += 1;
            }
        }
        std::mem::swap(&mut self.back, &mut self.dst_u);
        let fb = self.cfg.klt_fb_max_px > 0.0;
        if fb {
            // the backward track should land on the original point: start it there
            self.back.clear();
            for p in self.prev.pts.iter() {
                self.back.push(p);
            }
            // it starts where a good track ends, so it needs no pyramid: the base level alone.
            // VINS-Fusion's reverse check uses one level more; measured here, that costs ≈ 1 ms
            // per 1080p frame for the same disparity error (docs/speed.md)
            // the current frame's derivatives where the backward track reads them (its base
            // level: where the forward tracks ended)
            let t = std::time::Instant::now();
            self.cur.klt.ensure(&self.dst_u, 0)?;
            self.stages.derivatives_ms += t.elapsed().as_secs_f64() * 1e3;
            video::calc_optical_flow_pyr_lk(
                &self.cur.klt.pyr,
                &self.prev.klt.pyr,
                &self.dst_u,
                &mut self.back,
                &mut self.status_back,
                &mut self.err,
                w,
                0,
                crit,
                video::OPTFLOW_USE_INITIAL_FLOW,
                1e-4,
            )?;
        }
        let (wmax, hmax) = (self.cur.gray.cols() as f32, self.cur.gray.rows() as f32);
        for i in 0..self.prev.pts.len() {
            if self.status.get(i)? == 0 {
                continue;
            }
            let p = self.prev.pts.get(i)?;
            let q = self.dst_u.get(i)?;
            if !(q.x >= 0.0 && q.y >= 0.0 && q.x < wmax && q.y < hmax) {
                continue;
            }
            if fb {
                if self.status_back.get(i)? == 0 {
                    continue;
                }
                let b = self.back.get(i)?;
                let e = ((b.x - p.x).powi(2) + (b.y - p.y).powi(2)).sqrt();
                if e > self.cfg.klt_fb_max_px {
                    continue;
                }
            }
            self.src.push(p);
            self.dst.push(q);
        }
        Ok(())
    }

    /// The gain `a` and offset `b` that take the earlier frame's grey levels to the later one's
    /// (`a · g + b`) over where `h` (earlier px → later px) says they overlap: the two regions'
    /// means and standard deviations matched, on a grid of samples of a small pyramid level,
    /// samples saturated in either frame left out. Means and spreads, not a pixel-wise fit, so
    /// a prior a few pixels off does not bias it. `None` when the change is negligible, the
    /// samples too few, the quarters of the overlap disagree about it, or the gain is not an
    /// exposure change's.
    fn grey_level_match(&self, h: &Homography) -> Result<Option<(f64, f64)>, FrontEndError> {
        let n = self.prev.klt.len().min(self.cur.klt.len());
        if n == 0 {
            return Ok(None);
        }
        let mut l = 0usize;
        let long = |l: usize| -> Result<i32, FrontEndError> {
            let m = self.prev.klt.image(l)?;
            Ok(m.cols().max(m.rows()))
        };
        while l + 1 < n && long(l + 1)? >= GAIN_LEVEL_PX {
            l += 1;
        }
        let (p, c) = (self.prev.klt.image(l)?, self.cur.klt.image(l)?);
        let scale = f64::from(1u32 << l);
        let (pw, ph, cw, ch) = (p.cols(), p.rows(), c.cols(), c.rows());
        // the overlap's four quarters each on their own, and all of it
        let mut quarters = [GreyMoments::default(); 4];
        for gy in 0..GAIN_GRID {
            for gx in 0..GAIN_GRID {
                let u = (f64::from(gx) + 0.5) * f64::from(pw) / f64::from(GAIN_GRID);
                let v = (f64::from(gy) + 0.5) * f64::from(ph) / f64::from(GAIN_GRID);
                let Some((x, y)) = apply_h(h, u * scale, v * scale) else {
                    continue;
                };
                let (x, y) = (x / scale, y / scale);
                if !(x >= 0.0 && y >= 0.0 && x < f64::from(cw) && y < f64::from(ch)) {
                    continue;
                }
                let a = f64::from(*p.at_2d::<u8>(v as i32, u as i32)?);
                let b = f64::from(*c.at_2d::<u8>(y as i32, x as i32)?);
                if a.min(b) <= 1.0 || a.max(b) >= 254.0 {
                    continue;
                }
                let q = usize::from(gx >= GAIN_GRID / 2) + 2 * usize::from(gy >= GAIN_GRID / 2);
                quarters[q].add(a, b);
            }
        }
        let all = quarters
            .iter()
            .fold(GreyMoments::default(), |m, q| m.merged(q));
        if all.k < GAIN_MIN_SAMPLES {
            return Ok(None);
        }
        let Some(fit) = all.fit() else {
            return Ok(None);
        };
        let (a, b) = (fit.gain, fit.offset);
        if !(a.is_finite() && b.is_finite() && (1.0 / GAIN_MAX..=GAIN_MAX).contains(&a)) {
            return Ok(None);
        }
        // an exposure change is the same over the whole frame: the quarters' own fits
        // (those with samples enough) must agree on it better than it differs from none
        // (no allocation: the per-frame path allocates nothing after warm-up)
        let parts = quarters.map(|q| (q.k >= GAIN_MIN_SAMPLES / 4).then(|| q.fit()).flatten());
        if parts.iter().flatten().count() < 2 {
            return Ok(None);
        }
        let range = |f: fn(&GreyFit) -> f64| {
            parts.iter().flatten().map(f).fold(f64::INFINITY, f64::min)
                ..=parts
                    .iter()
                    .flatten()
                    .map(f)
                    .fold(f64::NEG_INFINITY, f64::max)
        };
        let (gains, shifts) = (range(|f| f.gain.ln()), range(|f| f.mean_change));
        let gain_seen =
            a.ln().abs() >= GAIN_NEGLIGIBLE.ln_1p() && a.ln().abs() > gains.end() - gains.start();
        let shift_seen = fit.mean_change.abs() >= GAIN_NEGLIGIBLE_SPREAD * fit.spread
            && fit.mean_change.abs() > shifts.end() - shifts.start();
        if !(gain_seen || shift_seen) {
            return Ok(None);
        }
        Ok(Some((a, b)))
    }

    /// Forward KLT of the earlier frame's points into `back`/`status`, started from `seed`
    /// (else where they are).
    fn klt_forward(
        &mut self,
        seed: Option<&Homography>,
        w: Size,
        crit: TermCriteria,
    ) -> Result<(), FrontEndError> {
        self.back.clear();
        let mut flags = 0;
        if let Some(h) = seed {
            for p in self.prev.pts.iter() {
                let q = apply_h(h, f64::from(p.x), f64::from(p.y));
                self.back
                    .push(q.map_or(p, |(x, y)| Point2f::new(x as f32, y as f32)));
            }
            flags = video::OPTFLOW_USE_INITIAL_FLOW;
        }
        let t = std::time::Instant::now();
        self.prev.klt.ensure(&self.prev.pts, self.cfg.klt_levels)?;
        self.stages.derivatives_ms += t.elapsed().as_secs_f64() * 1e3;
        video::calc_optical_flow_pyr_lk(
            &self.prev.klt.pyr,
            &self.cur.klt.pyr,
            &self.prev.pts,
            &mut self.back, // forward result lands here first
            &mut self.status,
            &mut self.err,
            w,
            self.cfg.klt_levels,
            crit,
            flags,
            1e-4,
        )?;
        Ok(())
    }

    /// The homography of the first pass's tracks (`back`/`status`) when it moves a corner of
    /// the image more than `klt_retrack_px` from where `seed` put it: the start of a second pass.
    fn consensus_away_from(
        &mut self,
        seed: &Homography,
    ) -> Result<Option<Homography>, FrontEndError> {
        if self.cfg.klt_retrack_px <= 0.0 {
            return Ok(None);
        }
        self.retrack_src.clear();
        self.retrack_dst.clear();
        for i in 0..self.prev.pts.len() {
            if self.status.get(i)? != 0 {
                self.retrack_src.push(self.prev.pts.get(i)?);
                self.retrack_dst.push(self.back.get(i)?);
            }
        }
        if self.retrack_src.len() < self.cfg.min_inliers.max(4) {
            return Ok(None);
        }
        let h = calib3d::find_homography_ext(
            &self.retrack_src,
            &self.retrack_dst,
            calib3d::RANSAC,
            self.cfg.ransac_threshold_px,
            &mut self.retrack_mask,
            self.cfg.ransac_max_iters,
            self.cfg.ransac_confidence,
        )?;
        // the checks the pair's own fit makes (the seed stays OpenCV's scaling of it)
        let Some(hm) = homography_of(&h)?.filter(|m| plausible(*m).is_some()) else {
            return Ok(None);
        };
        let inliers = cvcore::count_non_zero(&self.retrack_mask)?;
        if (inliers as usize) < self.cfg.min_inliers.max(4) {
            return Ok(None);
        }
        let (cols, rows) = (
            f64::from(self.prev.gray.cols()),
            f64::from(self.prev.gray.rows()),
        );
        let mut away = 0.0f64;
        for (x, y) in [(0.0, 0.0), (cols, 0.0), (0.0, rows), (cols, rows)] {
            let (Some(a), Some(b)) = (apply_h(&hm, x, y), apply_h(seed, x, y)) else {
                return Ok(None);
            };
            let d = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
            if !d.is_finite() {
                return Ok(None);
            }
            away = away.max(d);
        }
        Ok((away > self.cfg.klt_retrack_px).then_some(hm))
    }

    fn match_descriptors(&mut self) -> Result<(), FrontEndError> {
        let Some(m) = self.matcher.as_mut() else {
            return Ok(());
        };
        if self.prev.desc.empty() || self.cur.desc.empty() {
            return Ok(());
        }
        // OpenCV's matchers append to the output vectors (4.6: knnMatch and match do not clear
        // them): without clearing, every frame's matches were added to the last frame's
        self.knn.clear();
        self.matches.clear();
        if self.cfg.ratio_test > 0.0 {
            m.knn_train_match(
                &self.prev.desc,
                &self.cur.desc,
                &mut self.knn,
                2,
                &cvcore::no_array(),
                false,
            )?;
            for pair in self.knn.iter() {
                if pair.len() < 2 {
                    continue;
                }
                let (a, b) = (pair.get(0)?, pair.get(1)?);
                if a.distance < self.cfg.ratio_test * b.distance {
                    self.src.push(self.prev.kps.get(a.query_idx as usize)?.pt());
                    self.dst.push(self.cur.kps.get(a.train_idx as usize)?.pt());
                }
            }
        } else {
            m.train_match(
                &self.prev.desc,
                &self.cur.desc,
                &mut self.matches,
                &cvcore::no_array(),
            )?;
            for d in self.matches.iter() {
                self.src.push(self.prev.kps.get(d.query_idx as usize)?.pt());
                self.dst.push(self.cur.kps.get(d.train_idx as usize)?.pt());
            }
        }
        Ok(())
    }

    /// Stage 4: undistortion, RANSAC homography, inlier set and its statistics.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn fit(&mut self) -> Result<Result<(), NoEstimate>, FrontEndError> {
        self.fit_scaled(self.cfg.ransac_threshold_px)
    }

    /// [`Self::fit`] with the RANSAC threshold `threshold_px` (full-size px).
    fn fit_scaled(&mut self, threshold_px: f64) -> Result<Result<(), NoEstimate>, FrontEndError> {
        let r = self.fit_with(self.cfg.ransac_max_iters, threshold_px)?;
        // a low inlier ratio needs more iterations than the fast path's: those pairs only try
        // again with enough of them
        let retry = matches!(
            r,
            Err(NoEstimate::TooFewInliers | NoEstimate::DegenerateHomography)
        ) && self.src.len() >= self.cfg.min_inliers
            && self.cfg.ransac_max_iters < RETRY_RANSAC_ITERS;
        if retry {
            return self.fit_with(RETRY_RANSAC_ITERS, threshold_px);
        }
        Ok(r)
    }

    fn fit_with(
        &mut self,
        iters: i32,
        threshold_px: f64,
    ) -> Result<Result<(), NoEstimate>, FrontEndError> {
        self.obs.pairs.clear();
        self.src_u.clear();
        self.dst_u.clear();
        if self.src.len() < 4 {
            return Ok(Err(NoEstimate::TooFewMatches));
        }
        let (src, dst) = if let Some((k, d)) = &self.undistort {
            calib3d::undistort_points(&self.src, &mut self.src_u, k, d, &cvcore::no_array(), k)?;
            calib3d::undistort_points(&self.dst, &mut self.dst_u, k, d, &cvcore::no_array(), k)?;
            (&self.src_u, &self.dst_u)
        } else {
            (&self.src, &self.dst)
        };
        let h = calib3d::find_homography_ext(
            src,
            dst,
            calib3d::RANSAC,
            threshold_px,
            &mut self.mask,
            iters,
            self.cfg.ransac_confidence,
        )?;
        let Some(hm) = homography_of(&h)?.and_then(plausible) else {
            return Ok(Err(NoEstimate::DegenerateHomography));
        };
        let (mut ru, mut rv) = (0.0, 0.0);
        for i in 0..src.len() {
            if *self.mask.at::<u8>(i as i32)? == 0 {
                continue;
            }
            let p = src.get(i)?;
            let q = dst.get(i)?;
            let (x, y) = (f64::from(p.x), f64::from(p.y));
            let w = hm[2][0] * x + hm[2][1] * y + hm[2][2];
            let hx = (hm[0][0] * x + hm[0][1] * y + hm[0][2]) / w;
            let hy = (hm[1][0] * x + hm[1][1] * y + hm[1][2]) / w;
            ru += (f64::from(q.x) - hx).powi(2);
            rv += (f64::from(q.y) - hy).powi(2);
            self.obs.pairs.push(KeypointPair {
                prev_px: [x, y],
                cur_px: [f64::from(q.x), f64::from(q.y)],
            });
        }
        let n = self.obs.pairs.len();
        self.obs.homography = hm;
        if n < self.cfg.min_inliers.max(4) {
            return Ok(Err(NoEstimate::TooFewInliers));
        }
        // 8 homography parameters fitted to 2n coordinates: 4 degrees of freedom lost per axis
        let dof = (n as f64 - 4.0).max(1.0);
        self.obs.residual_sigma_px = [(ru / dof).sqrt(), (rv / dof).sqrt()];
        self.obs.update_disparity_stats();
        Ok(Ok(()))
    }

    /// Stage 5: the current frame becomes the earlier frame of the next pair.
    pub fn commit(&mut self, index: u64) {
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.has_prev = true;
        self.prev_index = index;
    }
}

/// Bucketing of `cands` over the configured grid of a `w × h` detection image.
fn select_candidates(
    b: &mut Bucketing,
    cands: &mut [Candidate],
    c: &FrontEndConfig,
    w: f32,
    h: f32,
) {
    if let Some([x0, y0, x1, y1]) = c.mask_rect {
        let inside = |k: &Candidate| {
            let (fx, fy) = (f64::from(k.x / w), f64::from(k.y / h));
            fx >= x0 && fx <= x1 && fy >= y0 && fy <= y1
        };
        // masked candidates keep their index (the KeyPoint path indexes raw_kps) but never win
        for k in cands.iter_mut().filter(|k| inside(k)) {
            k.response = f32::NEG_INFINITY;
        }
    }
    b.select(cands, w, h, c.grid_cols, c.grid_rows, c.max_features);
}

/// The KLT pyramid of `img` at the configured window and levels (its derivatives as
/// configured: [`FrontEndConfig::klt_sparse_derivatives`]).
fn klt_pyramid(cfg: &FrontEndConfig, img: &Mat, pyr: &mut KltPyramid) -> Result<(), FrontEndError> {
    pyr.build(
        img,
        cfg.klt_window_px,
        cfg.klt_levels,
        cfg.klt_sparse_derivatives,
    )?;
    Ok(())
}

/// `h` applied to (x, y); `None` where the point maps to infinity (|w| ≤ 10⁻⁹, or not a number).
fn apply_h(h: &Homography, x: f64, y: f64) -> Option<(f64, f64)> {
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    (w.abs() > 1e-9).then(|| {
        (
            (h[0][0] * x + h[0][1] * y + h[0][2]) / w,
            (h[1][0] * x + h[1][1] * y + h[1][2]) / w,
        )
    })
}

/// `h` scaled to h₂₂ = 1 if it is a plausible frame-to-frame homography: h₂₂ finite and not
/// near 0, every entry finite, the orientation kept and the scale within 0.2–5 (det of the
/// upper-left 2×2); `None` otherwise.
fn plausible(mut h: Homography) -> Option<Homography> {
    let h22 = h[2][2];
    if !h22.is_finite() || h22.abs() < 1e-12 {
        return None;
    }
    for v in h.iter_mut().flatten() {
        *v /= h22;
    }
    let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
    (h.iter().flatten().all(|v| v.is_finite()) && (0.2..=5.0).contains(&det)).then_some(h)
}

/// A 3×3 homography from OpenCV's result (`None`: empty or not 3×3).
fn homography_of(h: &Mat) -> Result<Option<Homography>, FrontEndError> {
    if h.empty() || h.rows() != 3 || h.cols() != 3 {
        return Ok(None);
    }
    let mut hm = [[0.0f64; 3]; 3];
    for (r, row) in hm.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *h.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    Ok(Some(hm))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `AssocPath::ALL` lists every path once, each at its own index (the front end's counts
    /// are indexed by it).
    #[test]
    fn every_path_is_listed_at_its_own_index() {
        for (i, p) in AssocPath::ALL.iter().enumerate() {
            assert_eq!(p.index(), i, "{}", p.as_str());
        }
        let names: std::collections::BTreeSet<&str> =
            AssocPath::ALL.iter().map(|p| p.as_str()).collect();
        assert_eq!(names.len(), AssocPath::ALL.len());
    }
}
