//! A downward rangefinder/altimeter on CAN: DroneCAN `uavcan.equipment.range_sensor.Measurement`
//! (data type id 1050) decoded from CAN 2.0 frames, and a SocketCAN source. Frames come in
//! through the `embedded_can::Frame` trait, so any CAN driver implementing it can feed the
//! decoder.
//!
//! Wire format (DroneCAN v0): 29-bit id = priority(5) · data type id(16) · service flag(1) ·
//! source node(7); each frame's last byte is the tail (start, end, toggle, transfer id). A
//! transfer longer than 7 bytes is split across frames, and its first frame begins with a
//! CRC-16-CCITT over the data type signature (8 bytes, little-endian) and the payload. The
//! Measurement payload is 15 bytes: timestamp uint56 µs, sensor_id uint8, beam orientation
//! (16 bits), field_of_view float16 rad, sensor_type uint5 + reading_type uint3, range float16 m.

use crate::clock::monotonic_us;
use crate::error::{ErrorKind, HalError, HalResult};
use embedded_can::{ExtendedId, Frame, Id};

/// DroneCAN data type id of range_sensor.Measurement.
pub const RANGE_MEASUREMENT_DTID: u16 = 1050;
/// Its data type signature (seeds the transfer CRC).
pub const RANGE_MEASUREMENT_SIGNATURE: u64 = 0x68FF_FE70_FC77_1952;
/// reading_type VALID_RANGE.
pub const READING_VALID_RANGE: u8 = 1;
const PAYLOAD_LEN: usize = 15;

/// One decoded measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeMeasurement {
    /// Sender's timestamp, µs (0 = not set by the sender).
    pub sensor_time_us: u64,
    /// Companion clock when the transfer completed, µs.
    pub received_us: u64,
    pub source_node: u8,
    pub sensor_id: u8,
    pub field_of_view_rad: f32,
    /// 0 undefined, 1 sonar, 2 lidar, 3 radar.
    pub sensor_type: u8,
    /// 0 undefined, 1 valid, 2 too close, 3 too far.
    pub reading_type: u8,
    pub range_m: f32,
}

/// A rangefinder reading beyond this is not a reading, m (DroneCAN's float16 reaches 65 504).
pub const MAX_PLAUSIBLE_RANGE_M: f32 = 1000.0;
/// A field of view outside (0, π] rad is not one.
pub const MAX_FIELD_OF_VIEW_RAD: f32 = std::f32::consts::PI;

impl RangeMeasurement {
    /// A valid reading that is physically possible: marked valid by the sensor, a finite range in
    /// (0, [`MAX_PLAUSIBLE_RANGE_M`]], a field of view that is finite and in [0, π] (0: not
    /// stated).
    pub fn is_valid(&self) -> bool {
        self.reading_type == READING_VALID_RANGE
            && self.range_m.is_finite()
            && self.range_m > 0.0
            && self.range_m <= MAX_PLAUSIBLE_RANGE_M
            && self.field_of_view_rad.is_finite()
            && (0.0..=MAX_FIELD_OF_VIEW_RAD).contains(&self.field_of_view_rad)
    }
}

fn crc_add(mut crc: u16, b: u8) -> u16 {
    crc ^= u16::from(b) << 8;
    for _ in 0..8 {
        crc = if crc & 0x8000 != 0 {
            (crc << 1) ^ 0x1021
        } else {
            crc << 1
        };
    }
    crc
}

/// Transfer CRC: CRC-16-CCITT (0x1021, init 0xFFFF) over the signature then the payload.
pub fn transfer_crc(signature: u64, payload: &[u8]) -> u16 {
    let mut crc = 0xFFFF;
    for i in 0..8 {
        crc = crc_add(crc, (signature >> (8 * i)) as u8);
    }
    payload.iter().fold(crc, |c, b| crc_add(c, *b))
}

/// IEEE 754 half → f32.
pub fn f16_to_f32(h: u16) -> f32 {
    half::f16::from_bits(h).to_f32()
}

/// f32 → IEEE 754 half (round to nearest even; for tests and the simulator).
pub fn f32_to_f16(v: f32) -> u16 {
    half::f16::from_f32(v).to_bits()
}

fn decode_payload(p: &[u8], source_node: u8, received_us: u64) -> Option<RangeMeasurement> {
    if p.len() < PAYLOAD_LEN {
        return None;
    }
    let mut ts = [0u8; 8];
    ts[..7].copy_from_slice(&p[..7]);
    Some(RangeMeasurement {
        sensor_time_us: u64::from_le_bytes(ts),
        received_us,
        source_node,
        sensor_id: p[7],
        field_of_view_rad: f16_to_f32(u16::from_le_bytes([p[10], p[11]])),
        sensor_type: p[12] >> 3,
        reading_type: p[12] & 0x07,
        range_m: f16_to_f32(u16::from_le_bytes([p[13], p[14]])),
    })
}

/// Encodes a measurement into its payload (the inverse of decoding; orientation left zero).
pub fn encode_payload(m: &RangeMeasurement) -> [u8; PAYLOAD_LEN] {
    let mut p = [0u8; PAYLOAD_LEN];
    p[..7].copy_from_slice(&m.sensor_time_us.to_le_bytes()[..7]);
    p[7] = m.sensor_id;
    p[10..12].copy_from_slice(&f32_to_f16(m.field_of_view_rad).to_le_bytes());
    p[12] = (m.sensor_type << 3) | (m.reading_type & 0x07);
    p[13..15].copy_from_slice(&f32_to_f16(m.range_m).to_le_bytes());
    p
}

/// The CAN frames (29-bit id, data) of one Measurement broadcast.
pub fn encode_frames(
    m: &RangeMeasurement,
    priority: u8,
    transfer_id: u8,
) -> Vec<(u32, heapless::Vec<u8, 8>)> {
    let id = (u32::from(priority & 0x1F) << 24)
        | (u32::from(RANGE_MEASUREMENT_DTID) << 8)
        | u32::from(m.source_node & 0x7F);
    let payload = encode_payload(m);
    let crc = transfer_crc(RANGE_MEASUREMENT_SIGNATURE, &payload);
    let mut stream = Vec::with_capacity(PAYLOAD_LEN + 2);
    stream.extend_from_slice(&crc.to_le_bytes());
    stream.extend_from_slice(&payload);
    let chunks: Vec<&[u8]> = stream.chunks(7).collect();
    let n = chunks.len();
    chunks
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut d: heapless::Vec<u8, 8> = heapless::Vec::new();
            let _ = d.extend_from_slice(c);
            let tail = (if i == 0 { 0x80 } else { 0 })
                | (if i + 1 == n { 0x40 } else { 0 })
                | (if i % 2 == 1 { 0x20 } else { 0 })
                | (transfer_id & 0x1F);
            let _ = d.push(tail);
            (id, d)
        })
        .collect()
}

/// Why a frame did not complete a measurement (counted, never a panic).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct DecoderStats {
    pub frames: u64,
    pub other_types: u64,
    pub bad_toggle_or_order: u64,
    pub bad_crc: u64,
    pub short_payload: u64,
    pub measurements: u64,
}

#[derive(Clone, Debug)]
struct Partial {
    node: u8,
    transfer_id: u8,
    toggle: bool,
    data: heapless::Vec<u8, 32>,
}

/// Reassembles Measurement transfers from any number of sender nodes (up to 8 at once).
#[derive(Debug, Default)]
pub struct RangeDecoder {
    partial: heapless::Vec<Partial, 8>,
    pub stats: DecoderStats,
}

impl RangeDecoder {
    /// Feeds one frame received at `now_us`; returns a measurement when a transfer completes.
    pub fn push<F: Frame>(&mut self, frame: &F, now_us: u64) -> Option<RangeMeasurement> {
        self.stats.frames += 1;
        let Id::Extended(id) = frame.id() else {
            self.stats.other_types += 1;
            return None;
        };
        let raw = id.as_raw();
        let service = raw & 0x80 != 0;
        let dtid = ((raw >> 8) & 0xFFFF) as u16;
        if service || dtid != RANGE_MEASUREMENT_DTID {
            self.stats.other_types += 1;
            return None;
        }
        let node = (raw & 0x7F) as u8;
        let data = frame.data();
        let Some((&tail, body)) = data.split_last() else {
            self.stats.bad_toggle_or_order += 1;
            return None;
        };
        let (sot, eot, toggle, tid) = (
            tail & 0x80 != 0,
            tail & 0x40 != 0,
            tail & 0x20 != 0,
            tail & 0x1F,
        );
        if sot && eot {
            return self.finish(body, node, now_us);
        }
        let slot = self.partial.iter().position(|p| p.node == node);
        if sot {
            if toggle {
                self.stats.bad_toggle_or_order += 1;
                return None;
            }
            let mut d = heapless::Vec::new();
            let _ = d.extend_from_slice(body);
            let p = Partial {
                node,
                transfer_id: tid,
                toggle: false,
                data: d,
            };
            match slot {
                Some(i) => self.partial[i] = p,
                None => {
                    if self.partial.is_full() {
                        self.partial.remove(0);
                    }
                    let _ = self.partial.push(p);
                }
            }
            return None;
        }
        let Some(i) = slot else {
            self.stats.bad_toggle_or_order += 1;
            return None;
        };
        let p = &mut self.partial[i];
        if p.transfer_id != tid || p.toggle == toggle || p.data.extend_from_slice(body).is_err() {
            self.stats.bad_toggle_or_order += 1;
            self.partial.remove(i);
            return None;
        }
        p.toggle = toggle;
        if !eot {
            return None;
        }
        let done = self.partial.remove(i);
        let Some((crc, payload)) = done.data.split_first_chunk::<2>() else {
            self.stats.short_payload += 1;
            return None;
        };
        if u16::from_le_bytes(*crc) != transfer_crc(RANGE_MEASUREMENT_SIGNATURE, payload) {
            self.stats.bad_crc += 1;
            return None;
        }
        self.finish(payload, node, now_us)
    }

    fn finish(&mut self, payload: &[u8], node: u8, now_us: u64) -> Option<RangeMeasurement> {
        match decode_payload(payload, node, now_us) {
            Some(m) => {
                self.stats.measurements += 1;
                Some(m)
            }
            None => {
                self.stats.short_payload += 1;
                None
            }
        }
    }
}

/// A source of downward range readings.
pub trait RangeSource: Send {
    /// The next complete measurement, `None` when nothing is waiting.
    ///
    /// # Errors
    /// The interface went down.
    fn poll(&mut self) -> HalResult<Option<RangeMeasurement>>;
}

/// DroneCAN rangefinder on a SocketCAN interface (`can0`, `vcan0`).
pub struct SocketCanRange {
    sock: socketcan::CanSocket,
    name: String,
    pub decoder: RangeDecoder,
}

impl SocketCanRange {
    /// # Errors
    /// No such interface, or the socket cannot be made non-blocking.
    pub fn open(ifname: &str) -> HalResult<Self> {
        use socketcan::Socket;
        let what = format!("CAN interface {ifname}");
        let sock = socketcan::CanSocket::open(ifname).map_err(|e| HalError::io(&what, &e))?;
        sock.set_nonblocking(true)
            .map_err(|e| HalError::io(&what, &e))?;
        Ok(Self {
            sock,
            name: what,
            decoder: RangeDecoder::default(),
        })
    }

    /// Sends one frame (tests and the simulator).
    ///
    /// # Errors
    /// Interface down.
    pub fn send(&self, id: u32, data: &[u8]) -> HalResult<()> {
        use socketcan::Socket;
        let eid = ExtendedId::new(id)
            .ok_or_else(|| HalError::new(ErrorKind::Config, "CAN id above 29 bits"))?;
        let f = socketcan::CanFrame::new(eid, data)
            .ok_or_else(|| HalError::new(ErrorKind::Config, "CAN frame longer than 8 bytes"))?;
        self.sock
            .write_frame(&f)
            .map_err(|e| HalError::io(&self.name, &e))
    }
}

impl RangeSource for SocketCanRange {
    fn poll(&mut self) -> HalResult<Option<RangeMeasurement>> {
        use socketcan::Socket;
        loop {
            match self.sock.read_frame() {
                Ok(f) => {
                    if let Some(m) = self.decoder.push(&f, monotonic_us()) {
                        return Ok(Some(m));
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) => return Err(HalError::io(&self.name, &e)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal frame type: the decoder takes any `embedded_can::Frame`.
    struct F(u32, heapless::Vec<u8, 8>);
    impl Frame for F {
        fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
            let Id::Extended(e) = id.into() else {
                return None;
            };
            heapless::Vec::from_slice(data)
                .ok()
                .map(|d| F(e.as_raw(), d))
        }
        fn new_remote(_: impl Into<Id>, _: usize) -> Option<Self> {
            None
        }
        fn is_extended(&self) -> bool {
            true
        }
        fn is_remote_frame(&self) -> bool {
            false
        }
        fn id(&self) -> Id {
            Id::Extended(ExtendedId::new(self.0).unwrap())
        }
        fn dlc(&self) -> usize {
            self.1.len()
        }
        fn data(&self) -> &[u8] {
            &self.1
        }
    }

    fn m(range: f32) -> RangeMeasurement {
        RangeMeasurement {
            sensor_time_us: 123_456_789,
            received_us: 0,
            source_node: 42,
            sensor_id: 3,
            field_of_view_rad: 0.05,
            sensor_type: 2,
            reading_type: READING_VALID_RANGE,
            range_m: range,
        }
    }

    #[test]
    fn half_floats() {
        for v in [0.0f32, 1.0, 0.05, 12.34, 42.0, 1000.0, -3.5] {
            let back = f16_to_f32(f32_to_f16(v));
            assert!((back - v).abs() <= v.abs() * 1e-3 + 1e-7, "{v} -> {back}");
        }
        // hand-checked IEEE values
        assert_eq!(f16_to_f32(0x3C00), 1.0);
        assert_eq!(f16_to_f32(0x4A40), 12.5);
        assert_eq!(f16_to_f32(0xC000), -2.0);
    }

    #[test]
    fn crc_reference_value() {
        // CRC-16/CCITT-FALSE of "123456789" is 0x29B1 (the standard check value)
        let mut crc = 0xFFFFu16;
        for b in b"123456789" {
            crc = crc_add(crc, *b);
        }
        assert_eq!(crc, 0x29B1);
    }

    #[test]
    fn three_frame_transfer_decodes() {
        let frames = encode_frames(&m(12.5), 16, 7);
        assert_eq!(frames.len(), 3, "15 bytes + CRC = 7 + 7 + 3");
        assert_eq!(frames[0].0 >> 8 & 0xFFFF, 1050);
        let mut d = RangeDecoder::default();
        let mut out = None;
        for (id, data) in &frames {
            out = d.push(&F::new(ExtendedId::new(*id).unwrap(), data).unwrap(), 99);
        }
        let got = out.expect("complete transfer");
        assert_eq!(got.range_m, 12.5);
        assert_eq!(got.sensor_time_us, 123_456_789);
        assert_eq!(
            (got.source_node, got.sensor_id, got.sensor_type),
            (42, 3, 2)
        );
        assert!(got.is_valid() && got.received_us == 99);
        assert!((got.field_of_view_rad - 0.05).abs() < 1e-4);
    }

    /// A reading marked valid is still checked against what a rangefinder can measure: 51 008 m
    /// or a field of view of −223 rad is not a reading (before: valid).
    #[test]
    fn impossible_readings_are_not_valid() {
        let ok = m(7.0);
        assert!(ok.is_valid());
        for bad in [
            RangeMeasurement {
                range_m: 51_008.0,
                ..ok
            },
            RangeMeasurement {
                field_of_view_rad: -223.0,
                ..ok
            },
            RangeMeasurement {
                field_of_view_rad: f32::NAN,
                ..ok
            },
            RangeMeasurement {
                range_m: f32::INFINITY,
                ..ok
            },
        ] {
            assert!(!bad.is_valid(), "{bad:?}");
        }
    }

    #[test]
    fn corrupt_lost_and_foreign_frames_are_counted() {
        let frames = encode_frames(&m(7.0), 16, 1);
        let mk = |(id, data): &(u32, heapless::Vec<u8, 8>)| {
            F::new(ExtendedId::new(*id).unwrap(), data).unwrap()
        };
        let mut d = RangeDecoder::default();
        // a flipped payload bit: CRC fails
        let mut bad = frames.clone();
        bad[1].1[2] ^= 0x10;
        for f in &bad {
            assert!(d.push(&mk(f), 0).is_none());
        }
        assert_eq!(d.stats.bad_crc, 1);
        // a lost middle frame: toggle breaks
        assert!(d.push(&mk(&frames[0]), 0).is_none());
        assert!(d.push(&mk(&frames[2]), 0).is_none());
        assert_eq!(d.stats.bad_toggle_or_order, 1);
        // another message type (esc.Status 1034) and a standard-id frame
        let other = (16u32 << 24) | (1034 << 8) | 5;
        assert!(d
            .push(
                &F::new(ExtendedId::new(other).unwrap(), &[0xC0]).unwrap(),
                0
            )
            .is_none());
        assert_eq!(d.stats.other_types, 1);
        // an empty frame
        let empty = (16u32 << 24) | (1050 << 8) | 5;
        assert!(d
            .push(&F::new(ExtendedId::new(empty).unwrap(), &[]).unwrap(), 0)
            .is_none());
        // and the intact transfer still decodes afterwards
        let mut out = None;
        for f in &frames {
            out = d.push(&mk(f), 0);
        }
        assert_eq!(out.map(|m| m.range_m), Some(7.0));
        // two senders interleaved
        let a = encode_frames(
            &RangeMeasurement {
                source_node: 10,
                ..m(3.0)
            },
            16,
            2,
        );
        let b = encode_frames(
            &RangeMeasurement {
                source_node: 11,
                ..m(4.0)
            },
            16,
            9,
        );
        let mut got = Vec::new();
        for i in 0..3 {
            got.extend(d.push(&mk(&a[i]), 0));
            got.extend(d.push(&mk(&b[i]), 0));
        }
        assert_eq!(
            got.iter().map(|m| m.range_m).collect::<Vec<_>>(),
            vec![3.0, 4.0]
        );
    }
}
