//! MAVLink over any byte stream: an incremental decoder that counts what it could not parse, an
//! encoder that keeps the sequence number, and an in-process duplex byte pipe for lock-step
//! tests (the same bytes a serial port or UDP socket would carry).

pub use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::error::MessageReadError;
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

/// Incremental MAVLink v1/v2 decoder over a byte source.
pub struct MavDecoder<R: Read> {
    reader: mavlink::MavlinkReader<R>,
    /// Messages decoded.
    pub decoded: u64,
    /// Frames that were skipped because they could not be parsed (unknown id, bad payload).
    pub bad_frames: u64,
    /// The last I/O error other than "no data yet".
    pub last_io_error: Option<String>,
}

impl<R: Read> MavDecoder<R> {
    pub fn new(source: R) -> Self {
        Self {
            reader: mavlink::MavlinkReader::new(source),
            decoded: 0,
            bad_frames: 0,
            last_io_error: None,
        }
    }
    /// The next complete message, or `None` when the source has nothing more for now.
    pub fn poll(&mut self) -> Option<(MavHeader, MavMessage)> {
        loop {
            match self.reader.read_any_message::<MavMessage>() {
                Ok(m) => {
                    self.decoded += 1;
                    return Some(m);
                }
                Err(MessageReadError::Parse(_)) => self.bad_frames += 1,
                Err(MessageReadError::Io(e)) => {
                    if !matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock
                            | io::ErrorKind::UnexpectedEof
                            | io::ErrorKind::TimedOut
                    ) {
                        self.last_io_error = Some(e.to_string());
                    }
                    return None;
                }
            }
        }
    }
    pub fn get_mut(&mut self) -> &mut R {
        self.reader.get_mut()
    }
}

/// MAVLink 2 encoder for one (system, component).
#[derive(Clone, Debug)]
pub struct MavEncoder {
    pub system_id: u8,
    pub component_id: u8,
    seq: u8,
}

impl MavEncoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            seq: 0,
        }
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
        mavlink::write_v2_msg(out, h, msg)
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
            let mut d = [0u8; 2048];
            let n = self.sock.recv(&mut d)?;
            self.buf.clear();
            self.buf.extend_from_slice(&d[..n]);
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
}

/// Reads a whole tlog. Each record is an 8-byte big-endian time stamp and one MAVLink v1 or v2
/// frame; a record that does not parse is counted, and the reader resynchronises on the next
/// byte that starts a plausible record (time stamp within a day of the previous one, then a
/// MAVLink start byte). Never panics on corrupt input.
pub fn read_tlog(bytes: &[u8]) -> (Vec<TlogRecord>, TlogStats) {
    const DAY_US: u64 = 86_400_000_000;
    let mut out = Vec::new();
    let mut st = TlogStats::default();
    let mut i = 0usize;
    let mut last_t: Option<u64> = None;
    let frame_len = |b: &[u8]| -> Option<usize> {
        match *b.first()? {
            0xFD => {
                let len = usize::from(*b.get(1)?);
                let signed = b.get(2)? & 0x01 != 0;
                Some(12 + len + if signed { 13 } else { 0 })
            }
            0xFE => Some(8 + usize::from(*b.get(1)?)),
            _ => None,
        }
    };
    let plausible = |i: usize, last: Option<u64>| -> bool {
        if i + 9 > bytes.len() {
            return false;
        }
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[i..i + 8]);
        let t = u64::from_be_bytes(ts);
        matches!(bytes[i + 8], 0xFD | 0xFE) && last.is_none_or(|l| t.abs_diff(l) < DAY_US)
    };
    while i + 9 <= bytes.len() {
        if !plausible(i, last_t) {
            i += 1;
            st.skipped_bytes += 1;
            continue;
        }
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[i..i + 8]);
        let t_us = u64::from_be_bytes(ts);
        let f = &bytes[i + 8..];
        let Some(n) = frame_len(f).filter(|n| *n <= f.len()) else {
            st.bad_frames += 1;
            break;
        };
        let mut dec = MavDecoder::new(&f[..n]);
        match dec.poll() {
            Some((header, message)) => {
                st.records += 1;
                last_t = Some(t_us);
                out.push(TlogRecord {
                    t_us,
                    header,
                    message,
                });
                i += 8 + n;
            }
            None => {
                // not a valid frame here: count it and look for the next record start
                st.bad_frames += 1;
                i += 1;
            }
        }
    }
    st.skipped_bytes += (bytes.len() - i) as u64;
    (out, st)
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
}
