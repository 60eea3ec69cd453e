//! Evaluation, as OpenVINS's ov_eval: it consumes the tracker's output rather than
//! re-implementing it. Dataset readers ([`dataset`]), alignment ([`align`]), the figures of
//! merit each defined once ([`metrics`]), trajectory records and their CSV ([`record`]), plots
//! ([`plot`]), recorded sequences through the tracker that flies ([`sequence`]) with a ground
//! vehicle's camera lever arm ([`lever`]), and real nadir flights against GPS ([`survey`]) with
//! a fixed-wing log's crab angle from its wind ([`wind`]).

pub mod align;
pub mod dataset;
pub mod lever;
pub mod metrics;
pub mod photos;
pub mod platform;
pub mod plot;
pub mod record;
pub mod sequence;
pub mod survey;
pub mod wind;
