//! MAVLink over any byte stream: an incremental decoder that counts what it could not parse, an
//! encoder that keeps the sequence number, and an in-process duplex byte pipe for lock-step
//! tests (the same bytes a serial port or UDP socket would carry).

pub use mavlink::dialects::ardupilotmega::MavMessage;
pub use mavlink::MavHeader;
use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::{Arc, Mutex};

/// One direction of an in-process byte pipe.
#[derive(Clone, Default, Debug)]
pub struct ByteQueue(Arc<Mutex<VecDeque<u8>>>);

impl ByteQueue {
    pub fn len(&self) -> usize {
        self.0.lock().map(|q| q.len()).unwrap_or(0)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Read for ByteQueue {
    /// Returns `WouldBlock` when empty: the decoder keeps partial frames and resumes later.
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut q = self
            .0
            .lock()
            .map_err(|_| io::Error::other("byte queue poisoned"))?;
        if q.is_empty() {
            return Err(io::ErrorKind::WouldBlock.into());
        }
        let n = buf.len().min(q.len());
        for (dst, src) in buf.iter_mut().zip(q.drain(..n)) {
            *dst = src;
        }
        Ok(n)
    }
}

impl Write for ByteQueue {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut q = self
            .0
            .lock()
            .map_err(|_| io::Error::other("byte queue poisoned"))?;
        q.extend(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// One end of a duplex in-process link.
#[derive(Clone, Debug)]
pub struct PipeEnd {
    pub rx: ByteQueue,
    pub tx: ByteQueue,
}

/// Two connected ends.
pub fn pipe() -> (PipeEnd, PipeEnd) {
    let (a, b) = (ByteQueue::default(), ByteQueue::default());
    (
        PipeEnd {
            rx: a.clone(),
            tx: b.clone(),
        },
        PipeEnd { rx: b, tx: a },
    )
}

/// Signing of MAVLink 2 frames (mavlink.io/en/guide/message_signing.html): a 32-byte key, our
/// output signed, unsigned input rejected.
pub type Signing = mavlink::SigningData;

/// A signing configuration for `key` on link `link_id`: outgoing frames signed, unsigned input
/// rejected (MAVLink 1 frames, which cannot be signed, too).
pub fn signing(key: [u8; 32], link_id: u8) -> Signing {
    mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, link_id, true, false))
}

/// What stands at the start of a byte window.
// returned by value once per frame: boxing the message would allocate per frame
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum FrameCheck {
    /// A frame with a valid checksum (and signature, when signing is on) that parsed.
    Valid {
        header: MavHeader,
        message: MavMessage,
        len: usize,
    },
    /// A frame start whose checksum or payload does not decode.
    Bad,
    /// A frame that decodes but is unsigned or wrongly signed while signing is required.
    Unsigned { len: usize },
    /// More bytes are needed to tell.
    Incomplete,
    /// Not a frame start byte.
    NotStart,
}

/// Length of the frame starting at `b[0]` from its header, or `None` when unknown yet.
fn frame_len(b: &[u8]) -> Option<Result<usize, ()>> {
    use mavlink::consts::{v2, CHECKSUM_SIZE, STX_SIZE};
    match *b.first()? {
        0xFE => Some(Ok(STX_SIZE + 5 + usize::from(*b.get(1)?) + CHECKSUM_SIZE)),
        0xFD => {
            let plen = usize::from(*b.get(1)?);
            let iflags = *b.get(2)?;
            if iflags & !v2::SUPPORTED_IFLAGS != 0 {
                return Some(Err(()));
            }
            let header = v2::MIN_HEADER_SIZE
                + if iflags & v2::IFLAG_SYSID32 != 0 {
                    v2::SYSID32_EXTRA_HEADER_SIZE
                } else {
                    0
                };
            let sig = if iflags & v2::IFLAG_SIGNED != 0 {
                v2::SIGNATURE_SIZE
            } else {
                0
            };
            Some(Ok(STX_SIZE + header + plen + CHECKSUM_SIZE + sig))
        }
        _ => Some(Err(())),
    }
}

/// Checks the frame at the start of `b`: checksum, signature (with `signing`), payload.
pub fn check_frame(b: &[u8], signing: Option<&Signing>) -> FrameCheck {
    use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavlinkVersion, Message};
    if !matches!(b.first(), Some(0xFD | 0xFE)) {
        return FrameCheck::NotStart;
    }
    let len = match frame_len(b) {
        None => return FrameCheck::Incomplete,
        Some(Err(())) => return FrameCheck::Bad,
        Some(Ok(n)) if n > b.len() => return FrameCheck::Incomplete,
        Some(Ok(n)) => n,
    };
    let (header, parsed, signed_ok) = if b[0] == 0xFE {
        let mut raw = MAVLinkV1MessageRaw::new();
        raw.as_mut_slice()[..len].copy_from_slice(&b[..len]);
        if !raw.has_valid_crc::<MavMessage>() {
            return FrameCheck::Bad;
        }
        let header = MavHeader {
            system_id: u32::from(raw.system_id()),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        let id = u32::from(raw.message_id());
        let parsed = MavMessage::parse(MavlinkVersion::V1, id, raw.payload());
        // MAVLink 1 cannot be signed
        (header, parsed, signing.is_none())
    } else {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.as_mut_slice()[..len].copy_from_slice(&b[..len]);
        if !raw.has_valid_crc::<MavMessage>() {
            return FrameCheck::Bad;
        }
        let header = MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        let id = raw.message_id();
        let parsed = MavMessage::parse(MavlinkVersion::V2, id, raw.payload());
        let ok = signing.is_none_or(|s| s.verify_signature(&raw));
        (header, parsed, ok)
    };
    match parsed {
        Ok(message) if signed_ok => FrameCheck::Valid {
            header,
            message,
            len,
        },
        Ok(_) => FrameCheck::Unsigned { len },
        Err(_) => FrameCheck::Bad,
    }
}

/// Bytes read from the source at a time.
const READ_CHUNK: usize = 4096;

/// Drops the consumed `buf[..start]`, then appends up to [`READ_CHUNK`] bytes from `source`:
/// the bytes read (0 at the end of the stream), or the read's error (nothing appended).
fn refill<R: Read>(source: &mut R, buf: &mut Vec<u8>, start: &mut usize) -> io::Result<usize> {
    if *start > 0 {
        buf.drain(..*start);
        *start = 0;
    }
    let have = buf.len();
    buf.resize(have + READ_CHUNK, 0);
    let r = source.read(&mut buf[have..]);
    buf.truncate(have + *r.as_ref().unwrap_or(&0));
    r
}

/// Incremental MAVLink v1/v2 decoder over a byte source: frames are found by their start byte
/// and length, checked by their checksum (and signature), and everything else is counted.
pub struct MavDecoder<R: Read> {
    source: R,
    buf: Vec<u8>,
    start: usize,
    signing: Option<std::sync::Arc<Signing>>,
    /// Messages decoded.
    pub decoded: u64,
    /// Frames that did not decode (bad checksum, unknown id, bad payload).
    pub bad_frames: u64,
    /// Bytes between frames (noise, a frame's remains after a bad checksum).
    pub skipped_bytes: u64,
    /// Frames rejected because signing is on and they were unsigned or wrongly signed.
    pub unsigned_rejected: u64,
    /// The last I/O error other than "no data yet".
    pub last_io_error: Option<String>,
}

impl<R: Read> MavDecoder<R> {
    pub fn new(source: R) -> Self {
        Self {
            source,
            buf: Vec::with_capacity(2 * READ_CHUNK),
            start: 0,
            signing: None,
            decoded: 0,
            bad_frames: 0,
            skipped_bytes: 0,
            unsigned_rejected: 0,
            last_io_error: None,
        }
    }

    /// Accepts only frames signed with `signing`'s key from now on. Share the state with the
    /// encoder of the same link ([`MavEncoder::sign_with`]): the newest timestamp received is
    /// then the least one signed with, as the protocol asks (a receiver refuses a link whose
    /// timestamps run behind its own, e.g. a companion without a clock that boots in the past).
    pub fn require_signing(&mut self, signing: std::sync::Arc<Signing>) {
        self.signing = Some(signing);
    }

    /// The next complete message, or `None` when the source has nothing more for now.
    pub fn poll(&mut self) -> Option<(MavHeader, MavMessage)> {
        loop {
            while self.start < self.buf.len() {
                match check_frame(&self.buf[self.start..], self.signing.as_deref()) {
                    FrameCheck::Valid {
                        header,
                        message,
                        len,
                    } => {
                        self.start += len;
                        self.decoded += 1;
                        return Some((header, message));
                    }
                    FrameCheck::Unsigned { len } => {
                        self.start += len;
                        self.unsigned_rejected += 1;
                    }
                    FrameCheck::Bad => {
                        // resynchronise on the next start byte
                        self.bad_frames += 1;
                        self.start += 1;
                        self.skipped_bytes += 1;
                    }
                    FrameCheck::NotStart => {
                        self.start += 1;
                        self.skipped_bytes += 1;
                    }
                    FrameCheck::Incomplete => break,
                }
            }
            match refill(&mut self.source, &mut self.buf, &mut self.start) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(e) => {
                    if !matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock
                            | io::ErrorKind::UnexpectedEof
                            | io::ErrorKind::TimedOut
                            | io::ErrorKind::Interrupted
                    ) {
                        self.last_io_error = Some(e.to_string());
                    }
                    return None;
                }
            }
        }
    }

    pub fn get_mut(&mut self) -> &mut R {
        &mut self.source
    }
}

/// MAVLink 2 encoder for one (system, component).
#[derive(Clone)]
pub struct MavEncoder {
    pub system_id: u8,
    pub component_id: u8,
    seq: u8,
    signing: Option<std::sync::Arc<Signing>>,
}

impl std::fmt::Debug for MavEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MavEncoder")
            .field("system_id", &self.system_id)
            .field("component_id", &self.component_id)
            .field("seq", &self.seq)
            .field("signed", &self.signing.is_some())
            .finish()
    }
}

impl MavEncoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            seq: 0,
            signing: None,
        }
    }

    /// Whether frames are signed.
    pub fn signs(&self) -> bool {
        self.signing.is_some()
    }

    /// Signs every frame from now on.
    pub fn sign_with(&mut self, signing: std::sync::Arc<Signing>) {
        self.signing = Some(signing);
    }
    /// Appends one MAVLink 2 frame to `out`.
    ///
    /// # Errors
    /// Only if the message cannot be serialised (not expected for generated messages).
    pub fn encode(&mut self, msg: &MavMessage, out: &mut impl Write) -> io::Result<()> {
        let h = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        mavlink::write_v2_msg_signed(out, h, msg, self.signing.as_deref())
            .map(|_| ())
            .map_err(|e| io::Error::other(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{ATTITUDE_DATA, HEARTBEAT_DATA};

    #[test]
    fn partial_frames_resume_and_garbage_is_skipped() {
        let (mut a, b) = pipe();
        let mut enc = MavEncoder::new(1, 1);
        let mut bytes = Vec::new();
        enc.encode(
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            &mut bytes,
        )
        .expect("encode");
        enc.encode(
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 7,
                roll: 0.1,
                ..Default::default()
            }),
            &mut bytes,
        )
        .expect("encode");
        let mut dec = MavDecoder::new(b.rx.clone());
        // garbage, then the first frame in two halves
        a.tx.write_all(&[0x00, 0x13, 0xFD, 0x01]).expect("w");
        let (first, rest) = bytes.split_at(5);
        a.tx.write_all(first).expect("w");
        assert!(dec.poll().is_none());
        a.tx.write_all(rest).expect("w");
        let (h, m) = dec.poll().expect("heartbeat");
        assert_eq!(h.sequence, 0);
        assert!(matches!(m, MavMessage::HEARTBEAT(_)));
        match dec.poll() {
            Some((h, MavMessage::ATTITUDE(d))) => {
                assert_eq!(h.sequence, 1);
                assert_eq!(d.time_boot_ms, 7);
            }
            o => panic!("expected ATTITUDE, got {o:?}"),
        }
        assert!(dec.poll().is_none());
        let _ = &mut a;
    }
}

/// A connected UDP socket as a byte link (one datagram per write). Non-blocking reads return
/// `WouldBlock` when no datagram is waiting.
pub struct UdpLink {
    sock: std::net::UdpSocket,
    buf: Vec<u8>,
    pos: usize,
}

impl UdpLink {
    /// Binds `local` and sends to `remote`.
    ///
    /// # Errors
    /// Bind or connect errors (address in use, bad address).
    pub fn new(local: std::net::SocketAddr, remote: std::net::SocketAddr) -> io::Result<Self> {
        let sock = std::net::UdpSocket::bind(local)?;
        sock.connect(remote)?;
        sock.set_nonblocking(true)?;
        Ok(Self {
            sock,
            buf: Vec::new(),
            pos: 0,
        })
    }
    pub fn local_addr(&self) -> io::Result<std::net::SocketAddr> {
        self.sock.local_addr()
    }
    /// A second handle on the same socket (one for reading, one for writing).
    ///
    /// # Errors
    /// The OS refused to duplicate the socket.
    pub fn try_clone(&self) -> io::Result<Self> {
        Ok(Self {
            sock: self.sock.try_clone()?,
            buf: Vec::new(),
            pos: 0,
        })
    }
    /// Sends to another peer from now on.
    ///
    /// # Errors
    /// Connect errors.
    pub fn connect(&self, remote: std::net::SocketAddr) -> io::Result<()> {
        self.sock.connect(remote)
    }
}

impl Read for UdpLink {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if self.pos >= self.buf.len() {
            // room for the largest datagram: none is cut short
            self.buf.resize(crate::link::MAX_DATAGRAM, 0);
            let n = self
                .sock
                .recv(&mut self.buf[..])
                .inspect_err(|_| self.buf.clear())?;
            self.buf.truncate(n);
            self.pos = 0;
        }
        let n = out.len().min(self.buf.len() - self.pos);
        out[..n].copy_from_slice(&self.buf[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

impl Write for UdpLink {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        self.sock.send(b)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// One tlog record: the 8-byte big-endian µs time stamp QGroundControl/MAVProxy write, and the
/// MAVLink frame after it.
#[derive(Clone, Debug)]
pub struct TlogRecord {
    pub t_us: u64,
    pub header: MavHeader,
    pub message: MavMessage,
}

/// Counters of a tlog read.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TlogStats {
    pub records: u64,
    /// Frames whose bytes were framed but did not decode (bad CRC, unknown id, truncated).
    pub bad_frames: u64,
    /// Bytes skipped while resynchronising on a record start.
    pub skipped_bytes: u64,
    /// Records whose time stamp jumped away and back (a corrupt stamp): given their
    /// neighbour's time.
    pub bad_timestamps: u64,
    /// Jumps between consecutive records larger than [`TLOG_MAX_JUMP_US`] that persist (the
    /// log was paused or two logs were joined), and the longest, µs.
    pub gaps: u64,
    pub longest_gap_us: u64,
    /// Steps back in time that persist (a ground station's clock corrected in flight, two logs
    /// joined out of order): the later records' times are moved on to continue from the last
    /// one (the log stays in time order), and the largest step, µs.
    pub steps_back: u64,
    pub largest_step_back_us: u64,
}

/// A step back in time smaller than this is records reordered in writing, not a clock step, µs.
pub const TLOG_STEP_BACK_US: u64 = 1_000_000;

/// Consecutive records more than this apart are a gap (or, if the next record comes back, a
/// corrupt time stamp), µs.
pub const TLOG_MAX_JUMP_US: u64 = 60_000_000;

/// A valid frame after 8 stamp bytes at the start of `b`: (stamp, header, message, record
/// length), `Err(true)` for a frame start that does not decode, `Err(false)` for no frame
/// start, `Ok(None)` when more bytes are needed.
fn record_at(b: &[u8]) -> Result<Option<TlogRecordLen>, bool> {
    if b.len() < 9 {
        return Ok(None);
    }
    let mut ts = [0u8; 8];
    ts.copy_from_slice(&b[..8]);
    match check_frame(&b[8..], None) {
        FrameCheck::Valid {
            header,
            message,
            len,
        } => Ok(Some((
            TlogRecord {
                t_us: u64::from_be_bytes(ts),
                header,
                message,
            },
            8 + len,
        ))),
        FrameCheck::Incomplete => Ok(None),
        FrameCheck::Bad | FrameCheck::Unsigned { .. } => Err(true),
        FrameCheck::NotStart => Err(false),
    }
}

type TlogRecordLen = (TlogRecord, usize);

/// Streams the records of a tlog (8-byte big-endian time stamp, one MAVLink v1 or v2 frame) from
/// any reader, holding only a read buffer and two records of look-ahead. A record is a stamp
/// followed by a frame whose checksum holds; bytes that are not are counted and skipped. A time
/// stamp that jumps more than [`TLOG_MAX_JUMP_US`] away from its neighbours and back is
/// corrupt (its record keeps its neighbour's time); a jump forward that persists is a gap,
/// counted; a step back of more than [`TLOG_STEP_BACK_US`] that persists is counted and the
/// records from it on are moved on in time to continue from the one before (so the records come
/// out in time order). Never panics on corrupt input.
pub struct TlogReader<R: Read> {
    source: R,
    buf: Vec<u8>,
    start: usize,
    eof: bool,
    ahead: VecDeque<TlogRecord>,
    last_t: Option<u64>,
    /// Added to every stamp from the last persistent step back on, µs.
    shift_us: u64,
    pub stats: TlogStats,
}

impl<R: Read> TlogReader<R> {
    pub fn new(source: R) -> Self {
        Self {
            source,
            buf: Vec::with_capacity(2 * READ_CHUNK),
            start: 0,
            eof: false,
            ahead: VecDeque::with_capacity(3),
            last_t: None,
            shift_us: 0,
            stats: TlogStats::default(),
        }
    }

    /// The next framed record in the file, before the time-stamp check.
    fn next_framed(&mut self) -> Option<TlogRecord> {
        loop {
            match record_at(&self.buf[self.start..]) {
                Ok(Some((r, n))) => {
                    self.start += n;
                    return Some(r);
                }
                Err(bad) => {
                    self.stats.bad_frames += u64::from(bad);
                    self.stats.skipped_bytes += 1;
                    self.start += 1;
                    continue;
                }
                Ok(None) if self.eof => {
                    // a record cut short at the end of the file
                    let rest = &self.buf[self.start..];
                    if rest.len() >= 9 && matches!(rest[8], 0xFD | 0xFE) {
                        self.stats.bad_frames += 1;
                    }
                    self.stats.skipped_bytes += rest.len() as u64;
                    self.start = self.buf.len();
                    return None;
                }
                Ok(None) => {}
            }
            match refill(&mut self.source, &mut self.buf, &mut self.start) {
                Ok(0) => self.eof = true,
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => self.eof = true,
            }
        }
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = TlogRecord;

    fn next(&mut self) -> Option<TlogRecord> {
        while self.ahead.len() < 3 {
            match self.next_framed() {
                Some(r) => self.ahead.push_back(r),
                None => break,
            }
        }
        let mut cur = self.ahead.pop_front()?;
        let shift = self.shift_us;
        cur.t_us = cur.t_us.saturating_add(shift);
        let near = |a: u64, b: u64| a.abs_diff(b) <= TLOG_MAX_JUMP_US;
        let next = self.ahead.front().map(|r| r.t_us.saturating_add(shift));
        let next2 = self.ahead.get(1).map(|r| r.t_us.saturating_add(shift));
        let back = |t: u64, prev: u64| t.saturating_add(TLOG_STEP_BACK_US) < prev;
        match (self.last_t, next) {
            (Some(prev), Some(n)) if !near(cur.t_us, prev) && near(n, prev) => {
                // away and back: a corrupt stamp
                self.stats.bad_timestamps += 1;
                cur.t_us = prev;
            }
            (None, Some(n)) if !near(cur.t_us, n) && next2.is_some_and(|n2| near(n, n2)) => {
                // the first stamp disagrees with the two after it
                self.stats.bad_timestamps += 1;
                cur.t_us = n;
            }
            (Some(prev), n) if back(cur.t_us, prev) && n.is_none_or(|n| back(n, prev)) => {
                // back, and the next record too: the clock stepped back; the log goes on
                // from the record before
                let step = prev - cur.t_us;
                self.stats.steps_back += 1;
                self.stats.largest_step_back_us = self.stats.largest_step_back_us.max(step);
                self.shift_us = self.shift_us.saturating_add(step);
                cur.t_us = prev;
            }
            (Some(prev), _) if !near(cur.t_us, prev) => {
                self.stats.gaps += 1;
                self.stats.longest_gap_us = self.stats.longest_gap_us.max(cur.t_us.abs_diff(prev));
            }
            _ => {}
        }
        self.last_t = Some(cur.t_us);
        self.stats.records += 1;
        Some(cur)
    }
}

/// Reads a whole tlog held in memory ([`TlogReader`] over the bytes).
pub fn read_tlog(bytes: &[u8]) -> (Vec<TlogRecord>, TlogStats) {
    let mut r = TlogReader::new(bytes);
    let recs: Vec<TlogRecord> = r.by_ref().collect();
    (recs, r.stats)
}

#[cfg(test)]
mod tlog_tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::ATTITUDE_DATA;

    fn record(t: u64, roll: f32, seq: u8) -> Vec<u8> {
        let mut v = t.to_be_bytes().to_vec();
        let mut e = MavEncoder::new(1, 1);
        for _ in 0..seq {
            e.encode(
                &MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
                &mut Vec::new(),
            )
            .ok();
        }
        e.encode(
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                roll,
                ..Default::default()
            }),
            &mut v,
        )
        .expect("encode");
        v
    }

    #[test]
    fn corrupt_and_truncated_records_are_counted_and_skipped() {
        let mut log = record(1_000_000, 0.1, 0);
        let mut bad = record(1_020_000, 0.2, 1);
        let k = bad.len() - 5;
        bad[k] ^= 0xFF; // CRC no longer matches
        log.extend(bad);
        log.extend([0x13, 0x37, 0x00]); // stray bytes
        log.extend(record(1_040_000, 0.3, 2));
        let mut cut = record(1_060_000, 0.4, 3);
        cut.truncate(cut.len() - 4);
        log.extend(cut);
        let (recs, st) = read_tlog(&log);
        let rolls: Vec<f32> = recs
            .iter()
            .filter_map(|r| {
                if let MavMessage::ATTITUDE(a) = &r.message {
                    Some(a.roll)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(rolls, vec![0.1, 0.3]);
        assert_eq!(recs[1].t_us, 1_040_000);
        assert!(st.bad_frames >= 2, "{st:?}");
        assert!(st.skipped_bytes > 0);
        // pure garbage: no panic, nothing decoded
        let junk: Vec<u8> = (0..5000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        let (r, _) = read_tlog(&junk);
        assert!(r.len() <= 1);
    }

    /// One flipped bit in the first time stamp costs that stamp, not the log; a stamp that
    /// jumps away and back is corrected; a jump that persists is a gap, counted, not chained.
    #[test]
    fn corrupt_stamps_are_repaired_and_gaps_counted() {
        let mut log = Vec::new();
        for k in 0..20u64 {
            log.extend(record(1_000_000 + k * 20_000, 0.1, k as u8));
        }
        log[0] ^= 0x40; // the first stamp's top byte
        let (recs, st) = read_tlog(&log);
        assert_eq!(recs.len(), 20, "{st:?}");
        assert_eq!(st.bad_timestamps, 1);
        assert_eq!(recs[0].t_us, recs[1].t_us);
        let mut spike = Vec::new();
        for k in 0..10u64 {
            let t = if k == 4 {
                9_000_000_000_000
            } else {
                1_000_000 + k * 20_000
            };
            spike.extend(record(t, 0.1, k as u8));
        }
        // 23 h later the log resumes
        for k in 0..5u64 {
            spike.extend(record(83_000_000_000 + k * 20_000, 0.2, k as u8));
        }
        let (recs, st) = read_tlog(&spike);
        assert_eq!(recs.len(), 15);
        assert_eq!(st.bad_timestamps, 1, "{st:?}");
        assert_eq!(recs[4].t_us, recs[3].t_us);
        assert_eq!(st.gaps, 1);
        assert!(st.longest_gap_us > 80_000_000_000);
        // streaming a reader gives the same as reading the bytes
        let streamed: Vec<u64> = TlogReader::new(&spike[..]).map(|r| r.t_us).collect();
        assert_eq!(streamed, recs.iter().map(|r| r.t_us).collect::<Vec<_>>());
    }

    /// A clock that steps back and stays back (30 s, then to before the log's start): counted,
    /// and the records after each step continue in time from the one before, so the log stays
    /// in time order and no time is lost; a small reorder is left as it is.
    #[test]
    fn a_clock_stepping_back_is_counted_and_the_log_stays_in_order() {
        let mut log = Vec::new();
        let mut k = 0u8;
        let mut add = |t: u64, log: &mut Vec<u8>| {
            log.extend(record(t, 0.1, k));
            k = k.wrapping_add(1);
        };
        for i in 0..10u64 {
            add(100_000_000 + i * 20_000, &mut log);
        }
        // 30 s back, for good
        for i in 0..10u64 {
            add(70_200_000 + i * 20_000, &mut log);
        }
        // then to before the log's start
        for i in 0..10u64 {
            add(5_000_000 + i * 20_000, &mut log);
        }
        // 5 ms back once (records written out of order): not a step
        add(5_175_000, &mut log);
        add(5_220_000, &mut log);
        let (recs, st) = read_tlog(&log);
        assert_eq!(recs.len(), 32);
        assert_eq!(st.steps_back, 2, "{st:?}");
        assert_eq!(st.gaps, 0, "{st:?}");
        assert!(st.largest_step_back_us > 65_000_000, "{st:?}");
        let t: Vec<u64> = recs.iter().map(|r| r.t_us).collect();
        assert!(t[..30].windows(2).all(|w| w[1] >= w[0]), "{t:?}");
        assert_eq!(t[30], t[29] - 5_000, "the reorder is left: {t:?}");
        // each segment's own spacing is kept: 30 records, 27 steps of 20 ms and the two steps
        // back made 0
        assert_eq!(t[29] - t[0], 27 * 20_000, "{t:?}");
    }
}
