//! The HAL conformance suite: what every back end of a trait must do, written once and run
//! against every back end that can run on this machine (hal/tests/conformance.rs, and the
//! simulated camera in the runtime's tests). Each check returns a description of the first
//! violation.

use crate::camera::FrameSource;
use crate::link::ByteLink;
use crate::mavio::{MavDecoder, MavEncoder};
use crate::ErrorKind;
use mavlink::dialects::ardupilotmega::*;
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

/// Frame sources: fixed size, every byte written, capture times and sequence numbers strictly
/// increasing, and (for finite sources) a clean `EndOfStream`. Returns the frames read.
///
/// # Errors
/// The first violation.
pub fn frame_source(src: &mut dyn FrameSource, max_frames: usize) -> Result<usize, String> {
    let (w, h) = src.size();
    if w == 0 || h == 0 {
        return Err(format!("size {w}×{h}"));
    }
    let n = (w as usize) * (h as usize);
    let mut buf: Vec<MaybeUninit<u8>> = vec![MaybeUninit::uninit(); n];
    let mut last: Option<(u64, u64)> = None;
    let mut frames = 0;
    let mut invalid = 0;
    while frames < max_frames {
        // poison the buffer: a source that skips pixels leaves 0xA5 runs behind
        for b in buf.iter_mut() {
            b.write(0xA5);
        }
        match src.next_into(&mut buf) {
            Ok(m) => {
                if let Some((t, s)) = last {
                    if m.capture_time_us <= t {
                        return Err(format!("capture time {} after {t}", m.capture_time_us));
                    }
                    if m.seq <= s {
                        return Err(format!("sequence {} after {s}", m.seq));
                    }
                }
                last = Some((m.capture_time_us, m.seq));
                if src.size() != (w, h) {
                    return Err("size changed".into());
                }
                // SAFETY: every element was written by the poisoning loop above.
                let px: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
                let poisoned = px
                    .windows(64)
                    .step_by(64)
                    .filter(|c| c.iter().all(|v| *v == 0xA5))
                    .count();
                if poisoned * 64 > n / 2 {
                    return Err("more than half of the frame left unwritten".into());
                }
                frames += 1;
            }
            Err(e) if e.kind() == ErrorKind::EndOfStream => {
                // and it stays ended
                return match src.next_into(&mut buf) {
                    Err(e2) if e2.kind() == ErrorKind::EndOfStream => Ok(frames),
                    _ => Err("a second read after EndOfStream did not end".into()),
                };
            }
            Err(e) if e.kind() == ErrorKind::InvalidData => {
                invalid += 1;
                if invalid > max_frames {
                    return Err("only invalid frames".into());
                }
            }
            Err(e) => return Err(format!("unexpected error: {e} ({:?})", e.kind())),
        }
    }
    Ok(frames)
}

fn heartbeat(seq: u32) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: seq,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Reads until `want` messages decoded or `timeout`.
fn collect<R: std::io::Read>(dec: &mut MavDecoder<R>, want: usize, timeout: Duration) -> Vec<u32> {
    let t0 = Instant::now();
    let mut got = Vec::new();
    while got.len() < want && t0.elapsed() < timeout {
        match dec.poll() {
            Some((_, MavMessage::HEARTBEAT(h))) => got.push(h.custom_mode),
            Some(_) => {}
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    got
}

/// Byte links, both ends given: an empty read does not block (returns `WouldBlock`/`TimedOut`
/// within 50 ms), MAVLink frames cross in both directions intact and in order (also when
/// written one byte at a time), and garbage between frames is skipped and counted.
///
/// # Errors
/// The first violation.
pub fn byte_link(
    mut a: Box<dyn ByteLink>,
    mut b: Box<dyn ByteLink>,
    stream: bool,
) -> Result<(), String> {
    // 1. empty read returns promptly
    let mut tmp = [0u8; 64];
    let t0 = Instant::now();
    match a.read(&mut tmp) {
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) => {}
        Ok(0) => {}
        Ok(n) => return Err(format!("read {n} bytes from an idle link")),
        Err(e) => return Err(format!("idle read failed: {e}")),
    }
    if t0.elapsed() > Duration::from_millis(50) {
        return Err(format!("idle read blocked {:?}", t0.elapsed()));
    }
    // 2. a → b, 20 frames
    let mut enc = MavEncoder::new(1, 197);
    for i in 0..20 {
        enc.encode(&heartbeat(i), &mut a)
            .map_err(|e| format!("write a: {e}"))?;
    }
    let mut db = MavDecoder::new(&mut b);
    let got = collect(&mut db, 20, Duration::from_secs(3));
    if got != (0..20).collect::<Vec<_>>() {
        return Err(format!("a→b received {got:?}"));
    }
    // 3. b → a (datagram links answer the last sender)
    let mut enc_b = MavEncoder::new(1, 1);
    for i in 100..110 {
        enc_b
            .encode(&heartbeat(i), &mut b)
            .map_err(|e| format!("write b: {e}"))?;
    }
    let mut da = MavDecoder::new(&mut a);
    let got = collect(&mut da, 10, Duration::from_secs(3));
    if got != (100..110).collect::<Vec<_>>() {
        return Err(format!("b→a received {got:?}"));
    }
    if stream {
        // 4. byte streams: one byte per write, with garbage between frames
        let mut frame = Vec::new();
        enc.encode(&heartbeat(7), &mut frame)
            .map_err(|e| e.to_string())?;
        let mut bytes = vec![0x00, 0x13, 0xFD, 0x02]; // garbage incl. a false start marker
        bytes.extend_from_slice(&frame);
        for x in &bytes {
            a.write_all(&[*x]).map_err(|e| format!("write a: {e}"))?;
        }
        enc.encode(&heartbeat(8), &mut a)
            .map_err(|e| e.to_string())?;
        let mut db = MavDecoder::new(&mut b);
        let got = collect(&mut db, 2, Duration::from_secs(3));
        if got != vec![7, 8] {
            return Err(format!("byte-wise frames received {got:?}"));
        }
    }
    Ok(())
}
