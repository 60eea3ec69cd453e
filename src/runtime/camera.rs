//! Camera role: frames from a [`FrameSource`] written straight into loaned iceoryx2 shared
//! memory, published with their capture time, and the estimator woken by an event.

use super::ipc::{self, IpcError, IpcSettings};
use super::Stop;
use iceoryx2::prelude::*;
use serde::Serialize;
use std::time::Duration;
use vouch_hal::camera::FrameSource;
use vouch_hal::clock::Clock;
use vouch_hal::payload::{flags, service, FrameHeader, Health, ROLE_CAMERA};
use vouch_hal::{ErrorKind, HalResult};

/// What the camera role did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CameraReport {
    pub frames: u64,
    pub bad_frames: u64,
    pub timeouts: u64,
    pub reopened: u64,
    pub ended: bool,
    pub width_px: u32,
    pub height_px: u32,
    /// Frame events that could not be sent (the estimator then wakes on its deadline).
    pub notify_errors: u64,
}

/// Why the camera role stopped.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("camera reports a 0×0 frame size")]
    NoSize,
    #[error("camera reopened with {w}×{h} px, the run started with {w0}×{h0}")]
    SizeChanged { w: u32, h: u32, w0: u32, h0: u32 },
}

/// Runs the camera role on an opened source until `stop` (or the end of a finite source);
/// a device that fails is reopened by `open` with backoff.
///
/// # Errors
/// iceoryx2 failed, or a reopened device changed its frame size.
pub fn run(
    ipc_settings: &IpcSettings,
    health_period_ms: u64,
    stop: &Stop,
    mut src: Box<dyn FrameSource>,
    mut open: impl FnMut() -> HalResult<Box<dyn FrameSource>>,
    clock: &dyn Clock,
) -> Result<CameraReport, CameraError> {
    let (w, h) = src.size();
    let n = (w as usize) * (h as usize);
    if n == 0 {
        return Err(CameraError::NoSize);
    }
    let node = ipc_settings.node("vouch-camera")?;
    let publisher = ipc::frames(&node)?
        .publisher_builder()
        .initial_max_slice_len(n)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(2)
        .create()
        .map_err(|e| ipc::err("frame publisher", e))?;
    let notifier = ipc::notifier(&node, service::FRAMES_EVENT)?;
    let mut health = ipc::HealthPublisher::new(&node, health_period_ms)?;
    let mut st = Health {
        role: ROLE_CAMERA,
        ..Health::default()
    };
    let mut rep = CameraReport {
        width_px: w,
        height_px: h,
        ..CameraReport::default()
    };
    let mut backoff_ms = 100u64;
    tracing::info!("camera: {w}×{h} px, publishing on {}", service::FRAMES);
    while !stop.is_set() {
        let mut sample = publisher
            .loan_slice_uninit(n)
            .map_err(|e| ipc::err("loan", e))?;
        match src.next_into(sample.payload_mut()) {
            Ok(meta) => {
                *sample.user_header_mut() = FrameHeader {
                    capture_time_us: meta.capture_time_us,
                    published_us: clock.now_us(),
                    seq: meta.seq,
                    width_px: w,
                    height_px: h,
                };
                // SAFETY: next_into returned Ok, so it wrote all n bytes of the payload.
                let sample = unsafe { sample.assume_init() };
                sample.send().map_err(|e| ipc::err("send", e))?;
                if notifier.notify().is_err() {
                    rep.notify_errors += 1;
                }
                rep.frames += 1;
                st.frames += 1;
                st.flags &= !flags::CAMERA_STALLED;
                backoff_ms = 100;
            }
            Err(e) => match e.kind() {
                ErrorKind::EndOfStream => {
                    tracing::info!("camera: {e}");
                    rep.ended = true;
                    st.flags |= flags::ENDED;
                    health.tick(clock.now_us(), &st);
                    break;
                }
                ErrorKind::InvalidData => {
                    rep.bad_frames += 1;
                    st.bad_input += 1;
                    tracing::warn!("camera: frame skipped: {e}");
                }
                ErrorKind::Timeout => {
                    rep.timeouts += 1;
                    st.camera_timeouts += 1;
                    st.flags |= flags::CAMERA_STALLED;
                }
                _ => {
                    rep.timeouts += 1;
                    st.camera_timeouts += 1;
                    st.flags |= flags::CAMERA_STALLED;
                    tracing::warn!("camera: {e}; reopening in {backoff_ms} ms");
                    drop(sample);
                    health.tick(clock.now_us(), &st);
                    std::thread::sleep(Duration::from_millis(backoff_ms));
                    backoff_ms = (backoff_ms * 2).min(5000);
                    match open() {
                        Ok(s) if s.size() == (w, h) => {
                            src = s;
                            rep.reopened += 1;
                        }
                        Ok(s) => {
                            return Err(CameraError::SizeChanged {
                                w: s.size().0,
                                h: s.size().1,
                                w0: w,
                                h0: h,
                            })
                        }
                        Err(e) => tracing::warn!("camera: reopen failed: {e}"),
                    }
                }
            },
        }
        health.tick(clock.now_us(), &st);
    }
    Ok(rep)
}
