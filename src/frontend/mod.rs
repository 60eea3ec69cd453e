//! OpenCV front end: preprocessing, detection, matching or KLT tracking, RANSAC homography, and
//! the per-pair statistics the models need. Mats and vectors are kept between frames and reused.

pub mod corners;
pub mod detect;
pub mod klt_pyramid;
pub mod phase;
pub mod pipeline;
pub mod preprocess;
pub mod solvers;

pub use detect::{DetectorKind, ALL_DETECTORS};
pub use pipeline::{
    AssocPath, Association, FrameOutcome, FrontEnd, FrontEndConfig, FrontEndError, ImageChecks,
    StageTimes,
};
pub use preprocess::{Preprocess, PreprocessKind};
