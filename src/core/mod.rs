//! Estimator core: the measurement models and their uncertainty. Plain data in, estimates out;
//! no I/O, no OpenCV, no clock reads.

pub mod attitude;
pub mod covariance;
pub mod dual;
pub mod estimator;
pub mod forward;
pub mod geometry;
pub mod model;
pub mod nadir;
pub mod observation;
pub mod recursive;
pub mod selfcal;
pub mod sources;

pub use covariance::{Cov2, EpochCorrelation, PositionUncertainty, StepTerms};
pub use estimator::{
    Estimator, EstimatorConfig, FrameSample, GapPrediction, StepInput, StepOutput, StepStatus,
};
pub use geometry::{Attitude, Intrinsics, Mount};
pub use model::{FrameInput, ModelInput, ModelKind, ModelStep};
pub use observation::{KeypointPair, NoEstimate, PairObservation};
pub use sources::{
    DepthSource, DisparityStatistic, PixelAveraging, PixelSigma, SourceSigmas, UncertaintyModel,
};
