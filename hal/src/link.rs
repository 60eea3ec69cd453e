//! Byte links to the autopilot: link strings as MAVLink tooling writes them, the back ends
//! (serial, UDP in/out, TCP out, tlog replay) and a reconnecting wrapper.
//!
//! Every back end reads without blocking: `read` returns `WouldBlock`/`TimedOut` when nothing
//! is there (the MAVLink decoder keeps partial frames and resumes); the caller paces its loop.
//! (A socket read timeout would not do: Linux rounds SO_RCVTIMEO up to a scheduler tick, 4 ms
//! at HZ = 250, which made a 200 Hz loop run at 60 % of real time.)

use crate::clock::monotonic_us;
use crate::error::{ErrorKind, HalError, HalResult};
use crate::mavio::read_tlog;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A byte link: anything `Read + Write` that can move to another thread.
pub trait ByteLink: Read + Write + Send {}
impl<T: Read + Write + Send> ByteLink for T {}

/// Most bytes a stream link holds back for the frame it could not finish (a MAVLink 2 frame
/// is at most 280 bytes).
pub const MAX_PENDING_BYTES: usize = 1024;

/// A stream (TCP, serial) written a frame at a time, never cut: each `write` is one frame
/// (the encoder hands a frame in one `write_all`). When the stream takes only part of a
/// frame (its send buffer full), the rest is kept and written before anything else; a frame
/// that arrives while a rest is still waiting, or when the stream takes nothing, is refused
/// whole (`WouldBlock`, which the bridge counts as a send error). A cut frame would corrupt
/// the next one too: the autopilot's parser takes the next frame's bytes as the cut frame's
/// payload.
pub struct WholeFrames<T> {
    inner: T,
    pending: Vec<u8>,
}

impl<T> WholeFrames<T> {
    pub fn new(inner: T) -> Self {
        Self {
            inner,
            pending: Vec::new(),
        }
    }
    pub fn get_ref(&self) -> &T {
        &self.inner
    }
    pub fn get_mut(&mut self) -> &mut T {
        &mut self.inner
    }
    /// Bytes of a frame still to write.
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }
}

/// An error that means "not now" on a non-blocking stream (nothing to read, the send
/// buffer full), not a failure of the link.
fn would_block(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

impl<T: Write> WholeFrames<T> {
    /// Writes what is pending; true when nothing is left.
    fn drain(&mut self) -> io::Result<bool> {
        while !self.pending.is_empty() {
            match self.inner.write(&self.pending) {
                Ok(0) => return Ok(false),
                Ok(n) => {
                    self.pending.drain(..n);
                }
                Err(e) if would_block(&e) => return Ok(false),
                Err(e) => {
                    self.pending.clear();
                    return Err(e);
                }
            }
        }
        Ok(true)
    }
}

impl<T: Write> Write for WholeFrames<T> {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        if !self.drain()? {
            return Err(io::ErrorKind::WouldBlock.into());
        }
        match self.inner.write(b) {
            Ok(0) if !b.is_empty() => Err(io::ErrorKind::WouldBlock.into()),
            Ok(n) if n < b.len() => {
                let rest = &b[n..];
                if rest.len() > MAX_PENDING_BYTES {
                    // not a frame: nothing to keep whole
                    return Ok(n);
                }
                self.pending.extend_from_slice(rest);
                Ok(b.len())
            }
            Err(e) if would_block(&e) => Err(io::ErrorKind::WouldBlock.into()),
            r => r,
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        self.drain().map(|_| ())
    }
}

impl<T: Read> Read for WholeFrames<T> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        self.inner.read(out)
    }
}

/// A parsed link string.
#[derive(Clone, Debug, PartialEq)]
pub enum LinkSpec {
    /// `serial:/dev/ttyAMA0:921600`.
    Serial { device: String, baud: u32 },
    /// `udpin:0.0.0.0:14550`: listen; reply to whoever spoke last.
    UdpIn(SocketAddr),
    /// `udpout:127.0.0.1:14550`: send to this address (ArduPilot SITL, mavproxy --out).
    UdpOut(SocketAddr),
    /// `tcpout:127.0.0.1:5760` (or `tcp:`, as in MAVProxy): connect (ArduPilot SITL's first
    /// serial port).
    TcpOut(SocketAddr),
    /// `tcpin:0.0.0.0:5760`: listen and serve one client at a time (a new one replaces a lost
    /// one).
    TcpIn(SocketAddr),
    /// `tlog:FILE[@fast]`: replay a telemetry log at its original pace (or as fast as read).
    Tlog {
        path: PathBuf,
        as_fast_as_possible: bool,
    },
}

const FORMS: &str = "serial:DEV:BAUD, udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, \
                     tcpout:HOST:PORT, tlog:FILE[@fast]";

impl LinkSpec {
    /// Parses a link string.
    ///
    /// # Errors
    /// Unknown scheme, bad address or baud rate, with the accepted forms in the message.
    pub fn parse(s: &str) -> HalResult<Self> {
        let bad = |why: String| {
            HalError::new(
                ErrorKind::Config,
                format!("link '{s}': {why} (forms: {FORMS})"),
            )
        };
        let (scheme, rest) = s.split_once(':').ok_or_else(|| bad("no scheme".into()))?;
        let addr = |r: &str| -> HalResult<SocketAddr> {
            r.to_socket_addrs()
                .map_err(|e| bad(format!("address '{r}': {e}")))?
                .next()
                .ok_or_else(|| bad(format!("address '{r}' resolves to nothing")))
        };
        match scheme {
            "serial" => {
                let (dev, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| bad("expected serial:DEV:BAUD".into()))?;
                let baud: u32 = baud
                    .parse()
                    .ok()
                    .filter(|b| *b > 0)
                    .ok_or_else(|| bad(format!("baud '{baud}' is not a positive number")))?;
                if dev.is_empty() {
                    return Err(bad("empty device".into()));
                }
                Ok(Self::Serial {
                    device: dev.into(),
                    baud,
                })
            }
            "udpin" => Ok(Self::UdpIn(addr(rest)?)),
            "udpout" => Ok(Self::UdpOut(addr(rest)?)),
            // MAVProxy and pymavlink read "udp:" as listen, other tools as send: say which
            "udp" => Err(bad(format!(
                "'udp:' is ambiguous (MAVProxy and pymavlink listen on it, others send to it): \
                 write udpin:{rest} to listen or udpout:{rest} to send"
            ))),
            "tcpout" | "tcp" => Ok(Self::TcpOut(addr(rest)?)),
            "tcpin" => Ok(Self::TcpIn(addr(rest)?)),
            "tlog" => {
                let (p, fast) = match rest.strip_suffix("@fast") {
                    Some(p) => (p, true),
                    None => (rest, false),
                };
                if p.is_empty() {
                    return Err(bad("empty path".into()));
                }
                Ok(Self::Tlog {
                    path: p.into(),
                    as_fast_as_possible: fast,
                })
            }
            _ => Err(bad(format!("unknown scheme '{scheme}'"))),
        }
    }

    /// Opens the link once.
    ///
    /// # Errors
    /// Missing/busy device, bad permissions, refused connection, unreadable log.
    pub fn open(&self) -> HalResult<Box<dyn ByteLink>> {
        Ok(match self {
            Self::Serial { device, baud } => {
                Box::new(WholeFrames::new(open_serial(device, *baud)?))
            }
            Self::UdpIn(a) => Box::new(UdpServer::bind(*a)?),
            Self::UdpOut(a) => Box::new(UdpClient::connect(*a)?),
            Self::TcpOut(a) => Box::new(TcpLink::connect(*a)?),
            Self::TcpIn(a) => Box::new(TcpServer::bind(*a)?),
            Self::Tlog {
                path,
                as_fast_as_possible,
            } => Box::new(TlogLink::open(path, *as_fast_as_possible)?),
        })
    }
}

/// Opens a serial port, 8N1, no flow control, non-blocking reads.
///
/// # Errors
/// Missing device, busy (another process), permission (dialout group).
pub fn open_serial(device: &str, baud: u32) -> HalResult<serialport::TTYPort> {
    serialport::new(device, baud)
        .timeout(Duration::ZERO)
        .open_native()
        .map_err(|e| {
            let kind = match e.kind() {
                serialport::ErrorKind::NoDevice => ErrorKind::NotFound,
                serialport::ErrorKind::Io(k) => HalError::io("", &io::Error::from(k)).kind(),
                _ => ErrorKind::Io,
            };
            let busy = e.description.contains("busy") || e.description.contains("Busy");
            HalError::new(
                if busy { ErrorKind::Busy } else { kind },
                format!("serial {device} at {baud} baud: {}", e.description),
            )
        })
}

/// UDP that listens and answers the last sender.
pub struct UdpServer {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    buf: Vec<u8>,
    pos: usize,
}

impl UdpServer {
    /// # Errors
    /// Address in use or not local.
    pub fn bind(a: SocketAddr) -> HalResult<Self> {
        let sock = UdpSocket::bind(a).map_err(|e| HalError::io(&format!("udpin:{a}"), &e))?;
        sock.set_nonblocking(true)
            .map_err(|e| HalError::io("udp", &e))?;
        Ok(Self {
            sock,
            peer: None,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            pos: 0,
        })
    }
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.sock.local_addr().ok()
    }
}

/// The largest UDP payload (65 535 − 8-byte UDP header − 20-byte IPv4 header), bytes.
pub const MAX_DATAGRAM: usize = 65_507;

fn read_datagrams(
    buf: &mut Vec<u8>,
    pos: &mut usize,
    out: &mut [u8],
    mut recv: impl FnMut(&mut [u8]) -> io::Result<usize>,
) -> io::Result<usize> {
    if *pos >= buf.len() {
        // room for the largest datagram UDP can carry: none is ever cut short
        buf.resize(MAX_DATAGRAM, 0);
        let n = match recv(&mut buf[..]) {
            Ok(n) => n,
            // an ICMP "port unreachable" from an earlier send: the peer is not up yet
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
                buf.clear();
                return Err(io::ErrorKind::WouldBlock.into());
            }
            Err(e) => {
                buf.clear();
                return Err(e);
            }
        };
        buf.truncate(n);
        *pos = 0;
    }
    let n = out.len().min(buf.len() - *pos);
    out[..n].copy_from_slice(&buf[*pos..*pos + n]);
    *pos += n;
    Ok(n)
}

impl Read for UdpServer {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let (sock, peer) = (&self.sock, &mut self.peer);
        read_datagrams(&mut self.buf, &mut self.pos, out, |d| {
            let (n, from) = sock.recv_from(d)?;
            *peer = Some(from);
            Ok(n)
        })
    }
}

impl Write for UdpServer {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        match self.peer {
            Some(p) => self.sock.send_to(b, p),
            None => Ok(b.len()), // nobody has spoken yet: nothing to answer
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// UDP that sends to a fixed address (and reads what comes back).
pub struct UdpClient {
    sock: UdpSocket,
    buf: Vec<u8>,
    pos: usize,
}

impl UdpClient {
    /// # Errors
    /// No local socket, or an address that cannot be connected.
    pub fn connect(a: SocketAddr) -> HalResult<Self> {
        let any: SocketAddr = if a.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let what = format!("udpout:{a}");
        let sock = UdpSocket::bind(any).map_err(|e| HalError::io(&what, &e))?;
        sock.connect(a).map_err(|e| HalError::io(&what, &e))?;
        sock.set_nonblocking(true)
            .map_err(|e| HalError::io(&what, &e))?;
        Ok(Self {
            sock,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            pos: 0,
        })
    }
}

impl Read for UdpClient {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let sock = &self.sock;
        read_datagrams(&mut self.buf, &mut self.pos, out, |d| sock.recv(d))
    }
}

impl Write for UdpClient {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        match self.sock.send(b) {
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(b.len()),
            r => r,
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// A TCP client; end of stream reads as a disconnect.
pub struct TcpLink {
    s: WholeFrames<TcpStream>,
}

impl TcpLink {
    /// # Errors
    /// Refused or timed-out connection (2 s).
    pub fn connect(a: SocketAddr) -> HalResult<Self> {
        let what = format!("tcpout:{a}");
        let s = TcpStream::connect_timeout(&a, Duration::from_secs(2))
            .map_err(|e| HalError::io(&what, &e))?;
        s.set_nodelay(true).map_err(|e| HalError::io(&what, &e))?;
        s.set_nonblocking(true)
            .map_err(|e| HalError::io(&what, &e))?;
        Ok(Self {
            s: WholeFrames::new(s),
        })
    }
}

impl Read for TcpLink {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        match self.s.read(out) {
            Ok(0) if !out.is_empty() => Err(io::Error::new(
                io::ErrorKind::ConnectionReset,
                "peer closed the connection",
            )),
            r => r,
        }
    }
}

impl Write for TcpLink {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        self.s.write(b)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.s.flush()
    }
}

/// A TCP server for one client at a time: reads would block until a client connects; a
/// client that leaves is replaced by the next one to connect; writes without a client are
/// dropped (nobody to answer, as [`UdpServer`]).
pub struct TcpServer {
    listener: std::net::TcpListener,
    client: Option<WholeFrames<TcpStream>>,
    /// Clients accepted so far.
    pub clients: u64,
}

impl TcpServer {
    /// # Errors
    /// Address in use or not local.
    pub fn bind(a: SocketAddr) -> HalResult<Self> {
        let what = format!("tcpin:{a}");
        let listener = std::net::TcpListener::bind(a).map_err(|e| HalError::io(&what, &e))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| HalError::io(&what, &e))?;
        Ok(Self {
            listener,
            client: None,
            clients: 0,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.listener.local_addr().ok()
    }

    /// The connected client, accepting one if there is none.
    fn client(&mut self) -> Option<&mut WholeFrames<TcpStream>> {
        if self.client.is_none() {
            if let Ok((s, _)) = self.listener.accept() {
                if s.set_nonblocking(true).is_ok() {
                    // latency over throughput; a failure leaves Nagle on, which still works
                    let _ = s.set_nodelay(true);
                    self.client = Some(WholeFrames::new(s));
                    self.clients += 1;
                }
            }
        }
        self.client.as_mut()
    }
}

impl Read for TcpServer {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let Some(c) = self.client() else {
            return Err(io::ErrorKind::WouldBlock.into());
        };
        match c.read(out) {
            Ok(0) if !out.is_empty() => {
                // the client left: wait for the next one
                self.client = None;
                Err(io::ErrorKind::WouldBlock.into())
            }
            Err(e) if !would_block(&e) => {
                self.client = None;
                Err(io::ErrorKind::WouldBlock.into())
            }
            r => r,
        }
    }
}

impl Write for TcpServer {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        let Some(c) = self.client() else {
            return Ok(b.len());
        };
        match c.write(b) {
            Err(e) if e.kind() != io::ErrorKind::WouldBlock => {
                self.client = None;
                Err(e)
            }
            r => r,
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        match self.client.as_mut() {
            Some(c) => c.flush(),
            None => Ok(()),
        }
    }
}

/// A tlog as a link: records are released at their original pace on the monotonic clock
/// (or all at once); what is written to it is counted and dropped.
pub struct TlogLink {
    bytes: Vec<u8>,
    /// (offset, length, log time µs) per record.
    records: Vec<(usize, usize, u64)>,
    next: usize,
    pos_in_record: usize,
    start: Option<(u64, u64)>,
    fast: bool,
    pub written_bytes: u64,
    /// Frames of the log that did not decode (counted by the reader, not replayed).
    pub bad_frames: u64,
}

impl TlogLink {
    /// # Errors
    /// Missing or unreadable file; a file with no MAVLink record at all.
    pub fn open(path: &std::path::Path, as_fast_as_possible: bool) -> HalResult<Self> {
        let what = path.display().to_string();
        let raw = std::fs::read(path).map_err(|e| HalError::io(&what, &e))?;
        let (recs, stats) = read_tlog(&raw);
        if recs.is_empty() {
            return Err(HalError::new(
                ErrorKind::InvalidData,
                format!("{what}: no MAVLink records (is it a tlog?)"),
            ));
        }
        let mut bytes = Vec::new();
        let mut records = Vec::with_capacity(recs.len());
        for r in &recs {
            let at = bytes.len();
            // re-framed as MAVLink 2 with the logged header (system, component, sequence)
            mavlink::write_v2_msg(&mut bytes, r.header, &r.message)
                .map_err(|e| HalError::new(ErrorKind::InvalidData, format!("{what}: {e}")))?;
            records.push((at, bytes.len() - at, r.t_us));
        }
        Ok(Self {
            bytes,
            records,
            next: 0,
            pos_in_record: 0,
            start: None,
            fast: as_fast_as_possible,
            written_bytes: 0,
            bad_frames: stats.bad_frames,
        })
    }
}

impl Read for TlogLink {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let Some(&(off, len, t)) = self.records.get(self.next) else {
            return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "end of log"));
        };
        let now = monotonic_us();
        let (t0_log, t0_wall) = *self.start.get_or_insert((t, now));
        if !self.fast && t.saturating_sub(t0_log) > now - t0_wall {
            return Err(io::ErrorKind::WouldBlock.into());
        }
        let rest = &self.bytes[off + self.pos_in_record..off + len];
        let n = out.len().min(rest.len());
        out[..n].copy_from_slice(&rest[..n]);
        self.pos_in_record += n;
        if self.pos_in_record == len {
            self.next += 1;
            self.pos_in_record = 0;
        }
        Ok(n)
    }
}

impl Write for TlogLink {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        self.written_bytes += b.len() as u64;
        Ok(b.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// One half of a link shared between a reader and a writer (`split`).
pub struct Half<T>(Arc<Mutex<T>>);

/// Splits a link into a read half and a write half over one lock.
pub fn split<T: Read + Write>(t: T) -> (Half<T>, Half<T>) {
    let a = Arc::new(Mutex::new(t));
    (Half(a.clone()), Half(a))
}

impl<T: Read> Read for Half<T> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        match self.0.lock() {
            Ok(mut t) => t.read(out),
            Err(_) => Err(io::Error::other("link lock poisoned")),
        }
    }
}

impl<T: Write> Write for Half<T> {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        match self.0.lock() {
            Ok(mut t) => t.write(b),
            Err(_) => Err(io::Error::other("link lock poisoned")),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Link health, shared by the read and write halves.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LinkStats {
    pub connected: bool,
    pub reconnects: u64,
    pub failed_attempts: u64,
    /// Bytes that could not be written because the link was down (counted, not silent).
    pub dropped_tx_bytes: u64,
    pub last_error: Option<String>,
}

struct Shared {
    spec: LinkSpec,
    link: Option<Box<dyn ByteLink>>,
    next_attempt_us: u64,
    backoff_us: u64,
    stats: LinkStats,
}

/// Backoff between reconnect attempts: 100 ms doubling to 5 s.
const BACKOFF_MIN_US: u64 = 100_000;
const BACKOFF_MAX_US: u64 = 5_000_000;

impl Shared {
    fn fail(&mut self, e: &io::Error) {
        self.link = None;
        self.stats.connected = false;
        self.stats.last_error = Some(e.to_string());
        self.next_attempt_us = monotonic_us() + self.backoff_us;
    }
    fn ensure(&mut self) -> bool {
        if self.link.is_some() {
            return true;
        }
        let now = monotonic_us();
        if now < self.next_attempt_us {
            return false;
        }
        match self.spec.open() {
            Ok(l) => {
                self.link = Some(l);
                self.stats.connected = true;
                self.stats.reconnects += 1;
                self.backoff_us = BACKOFF_MIN_US;
                true
            }
            Err(e) => {
                self.stats.failed_attempts += 1;
                self.stats.last_error = Some(e.to_string());
                self.next_attempt_us = now + self.backoff_us;
                self.backoff_us = (self.backoff_us * 2).min(BACKOFF_MAX_US);
                false
            }
        }
    }
}

fn is_disconnect(e: &io::Error) -> bool {
    use io::ErrorKind as K;
    matches!(
        e.kind(),
        K::ConnectionReset | K::ConnectionAborted | K::BrokenPipe | K::NotConnected
    ) || e.raw_os_error() == Some(libc::EIO)
        || e.raw_os_error() == Some(libc::ENXIO)
        || e.raw_os_error() == Some(libc::ENODEV)
}

/// A link that reopens itself with backoff when the peer or device goes away (unplugged
/// cable, restarted SITL, closed TCP). Split into a read and a write half for the bridge.
#[derive(Clone)]
pub struct ReconnectingLink(Arc<Mutex<Shared>>);

impl ReconnectingLink {
    /// Opens `spec` now; a failure here is returned (a link that never worked is a
    /// configuration problem), later failures reconnect.
    ///
    /// # Errors
    /// The first open failed.
    pub fn open(spec: LinkSpec) -> HalResult<Self> {
        let link = spec.open()?;
        Ok(Self(Arc::new(Mutex::new(Shared {
            spec,
            link: Some(link),
            next_attempt_us: 0,
            backoff_us: BACKOFF_MIN_US,
            stats: LinkStats {
                connected: true,
                ..LinkStats::default()
            },
        }))))
    }

    pub fn stats(&self) -> LinkStats {
        self.0.lock().map(|s| s.stats.clone()).unwrap_or_default()
    }

    /// (connected, reconnects) without copying the error text: for a loop that checks often.
    pub fn state(&self) -> (bool, u64) {
        self.0
            .lock()
            .map(|s| (s.stats.connected, s.stats.reconnects))
            .unwrap_or((false, 0))
    }
}

impl Read for ReconnectingLink {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let Ok(mut s) = self.0.lock() else {
            return Err(io::Error::other("link lock poisoned"));
        };
        if !s.ensure() {
            return Err(io::ErrorKind::WouldBlock.into());
        }
        let r = s.link.as_mut().map(|l| l.read(out));
        match r {
            Some(Err(e)) if is_disconnect(&e) => {
                s.fail(&e);
                Err(io::ErrorKind::WouldBlock.into())
            }
            Some(r) => r,
            None => Err(io::ErrorKind::WouldBlock.into()),
        }
    }
}

impl Write for ReconnectingLink {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        let Ok(mut s) = self.0.lock() else {
            return Err(io::Error::other("link lock poisoned"));
        };
        if !s.ensure() {
            s.stats.dropped_tx_bytes += b.len() as u64;
            return Ok(b.len());
        }
        let r = s.link.as_mut().map(|l| l.write(b));
        match r {
            Some(Err(e)) if is_disconnect(&e) => {
                s.fail(&e);
                s.stats.dropped_tx_bytes += b.len() as u64;
                Ok(b.len())
            }
            Some(r) => r,
            None => Ok(b.len()),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_strings() {
        assert_eq!(
            LinkSpec::parse("serial:/dev/ttyAMA0:921600").unwrap(),
            LinkSpec::Serial {
                device: "/dev/ttyAMA0".into(),
                baud: 921_600
            }
        );
        assert_eq!(
            LinkSpec::parse("udpin:0.0.0.0:14550").unwrap(),
            LinkSpec::UdpIn(([0, 0, 0, 0], 14550).into())
        );
        assert_eq!(
            LinkSpec::parse("udpout:127.0.0.1:14551").unwrap(),
            LinkSpec::UdpOut(([127, 0, 0, 1], 14551).into())
        );
        assert_eq!(
            LinkSpec::parse("tcpout:127.0.0.1:5760").unwrap(),
            LinkSpec::TcpOut(([127, 0, 0, 1], 5760).into())
        );
        assert_eq!(
            LinkSpec::parse("tcp:127.0.0.1:5760").unwrap(),
            LinkSpec::TcpOut(([127, 0, 0, 1], 5760).into())
        );
        assert_eq!(
            LinkSpec::parse("tcpin:0.0.0.0:5760").unwrap(),
            LinkSpec::TcpIn(([0, 0, 0, 0], 5760).into())
        );
        let e = LinkSpec::parse("udp:127.0.0.1:14550")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("udpin:127.0.0.1:14550") && e.contains("udpout:127.0.0.1:14550"),
            "{e}"
        );
        assert_eq!(
            LinkSpec::parse("tlog:a.tlog@fast").unwrap(),
            LinkSpec::Tlog {
                path: "a.tlog".into(),
                as_fast_as_possible: true
            }
        );
        for bad in [
            "",
            "ttyAMA0",
            "serial:/dev/ttyS0",
            "serial:/dev/ttyS0:fast",
            "serial::57600",
            "udpin:nohost",
            "bogus:1.2.3.4:5",
            "tlog:",
        ] {
            assert_eq!(
                LinkSpec::parse(bad).unwrap_err().kind(),
                ErrorKind::Config,
                "{bad}"
            );
        }
    }

    #[test]
    fn tcp_server_serves_one_client_then_the_next() {
        let mut srv = TcpServer::bind(([127, 0, 0, 1], 0).into()).unwrap();
        let at = srv.local_addr().unwrap();
        let mut buf = [0u8; 16];
        // nobody yet: reads would block, writes are dropped
        assert_eq!(
            srv.read(&mut buf).unwrap_err().kind(),
            io::ErrorKind::WouldBlock
        );
        assert_eq!(srv.write(b"lost").unwrap(), 4);
        for round in 1..=2u8 {
            let mut c = TcpStream::connect(at).unwrap();
            c.write_all(&[round; 3]).unwrap();
            let mut got = Vec::new();
            for _ in 0..2000 {
                match srv.read(&mut buf) {
                    Ok(n) => got.extend_from_slice(&buf[..n]),
                    Err(e) => assert_eq!(e.kind(), io::ErrorKind::WouldBlock),
                }
                if got.len() >= 3 {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            assert_eq!(got, vec![round; 3]);
            srv.write_all(b"ok").unwrap();
            let mut back = [0u8; 2];
            c.read_exact(&mut back).unwrap();
            assert_eq!(&back, b"ok");
            drop(c);
            // the server notices the client left and goes back to waiting
            for _ in 0..2000 {
                if srv.read(&mut buf).is_err() && srv.client.is_none() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            assert!(srv.client.is_none());
            assert_eq!(srv.clients, u64::from(round));
        }
    }

    #[test]
    fn missing_serial_device_is_not_found() {
        let e = LinkSpec::parse("serial:/dev/does-not-exist:57600")
            .unwrap()
            .open()
            .err()
            .unwrap();
        assert_eq!(e.kind(), ErrorKind::NotFound, "{e}");
        assert!(e.to_string().contains("/dev/does-not-exist"));
    }

    /// A stream whose send buffer takes `budget` bytes until the peer reads more.
    struct Throttled {
        sent: Vec<u8>,
        budget: usize,
    }

    impl Write for Throttled {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            if self.budget == 0 {
                return Err(io::ErrorKind::WouldBlock.into());
            }
            let n = self.budget.min(b.len());
            self.budget -= n;
            self.sent.extend_from_slice(&b[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    /// Sends 300 ATTITUDE frames into a stream that takes 23 bytes between two of them; returns
    /// the frames the sender was told went out, and the receiver's decoder.
    fn send_throttled(whole: bool) -> (u64, crate::mavio::MavDecoder<io::Cursor<Vec<u8>>>) {
        use crate::mavio::{MavDecoder, MavEncoder};
        use mavlink::dialects::ardupilotmega::{MavMessage, ATTITUDE_DATA};
        let mut enc = MavEncoder::new(1, 191);
        let mut raw = Throttled {
            sent: Vec::new(),
            budget: 0,
        };
        let mut wrapped = WholeFrames::new(Throttled {
            sent: Vec::new(),
            budget: 0,
        });
        let mut ok = 0u64;
        for i in 0..300u32 {
            let m = MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: i,
                roll: 0.01 * i as f32,
                // the last field set: the frame is not trimmed (40 bytes)
                yawspeed: 0.5,
                ..Default::default()
            });
            let r = if whole {
                wrapped.get_mut().budget += 23;
                enc.encode(&m, &mut wrapped)
            } else {
                raw.budget += 23;
                enc.encode(&m, &mut raw)
            };
            ok += u64::from(r.is_ok());
        }
        let sent = if whole {
            assert!(wrapped.pending_len() <= MAX_PENDING_BYTES);
            std::mem::take(&mut wrapped.get_mut().sent)
        } else {
            raw.sent
        };
        let mut dec = MavDecoder::new(io::Cursor::new(sent));
        while dec.poll().is_some() {}
        (ok, dec)
    }

    #[test]
    fn a_full_stream_refuses_whole_frames_and_never_cuts_one() {
        // cut frames: the receiver sees broken frames
        let (_, raw) = send_throttled(false);
        assert!(
            raw.bad_frames > 0,
            "the test must cut frames: {} decoded, {} bad, {} skipped",
            raw.decoded,
            raw.bad_frames,
            raw.skipped_bytes
        );
        // whole frames: every frame the sender was told went out arrives, none is broken
        let (ok, dec) = send_throttled(true);
        assert!(ok > 50 && ok < 300, "ok {ok}: some sent, some refused");
        assert_eq!(dec.bad_frames, 0);
        assert_eq!(dec.skipped_bytes, 0);
        // the last accepted frame may still be partly pending
        assert!(
            dec.decoded + 1 >= ok && dec.decoded <= ok,
            "{} of {ok}",
            dec.decoded
        );
    }
}
