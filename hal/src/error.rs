//! The one error type of the HAL: what failed, where, and a [`ErrorKind`] a caller can act on.

use std::fmt;

/// What kind of failure, for deciding what to do (retry, give up, report).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// A device, file or folder that does not exist.
    NotFound,
    /// A device or port another process holds.
    Busy,
    /// Permission denied (dialout/video group, root for vcan).
    Permission,
    /// Nothing arrived in time.
    Timeout,
    /// The peer or device went away (cable, unplug, closed socket): reconnect.
    Disconnected,
    /// Bytes or an image that cannot be decoded.
    InvalidData,
    /// A back end, pixel format or feature this build or this machine lacks.
    Unsupported,
    /// A malformed link/camera string or setting.
    Config,
    /// End of a finite source (video file, image folder, log).
    EndOfStream,
    /// Any other I/O failure.
    Io,
}

/// A HAL failure: kind, and a message naming what and where.
#[derive(Debug)]
pub struct HalError {
    kind: ErrorKind,
    msg: String,
    source: Option<std::io::Error>,
}

impl HalError {
    pub fn new(kind: ErrorKind, msg: impl Into<String>) -> Self {
        Self {
            kind,
            msg: msg.into(),
            source: None,
        }
    }

    pub fn kind(&self) -> ErrorKind {
        self.kind
    }

    /// An `std::io::Error` on `what`, classified.
    pub fn io(what: &str, e: &std::io::Error) -> Self {
        use std::io::ErrorKind as K;
        let kind = match e.kind() {
            K::NotFound => ErrorKind::NotFound,
            K::PermissionDenied => ErrorKind::Permission,
            K::AddrInUse | K::ResourceBusy => ErrorKind::Busy,
            K::TimedOut | K::WouldBlock => ErrorKind::Timeout,
            K::ConnectionRefused
            | K::ConnectionReset
            | K::ConnectionAborted
            | K::BrokenPipe
            | K::NotConnected
            | K::UnexpectedEof => ErrorKind::Disconnected,
            K::InvalidData => ErrorKind::InvalidData,
            K::Unsupported => ErrorKind::Unsupported,
            _ if e.raw_os_error() == Some(16) => ErrorKind::Busy, // EBUSY
            _ => ErrorKind::Io,
        };
        Self {
            kind,
            msg: format!("{what}: {e}"),
            source: Some(std::io::Error::new(e.kind(), e.to_string())),
        }
    }

    /// An `std::io::Error` on `what`, classified, keeping the error itself as the source.
    pub fn from_io(what: &str, e: std::io::Error) -> Self {
        let mut h = Self::io(what, &e);
        h.source = Some(e);
        h
    }
}

impl fmt::Display for HalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.msg)
    }
}

impl std::error::Error for HalError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.source
            .as_ref()
            .map(|e| e as &(dyn std::error::Error + 'static))
    }
}

pub type HalResult<T> = Result<T, HalError>;

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error;

    #[test]
    fn io_errors_keep_their_source() {
        let e = HalError::from_io(
            "/dev/ttyAMA0",
            std::io::Error::new(std::io::ErrorKind::PermissionDenied, "denied"),
        );
        assert_eq!(e.kind(), ErrorKind::Permission);
        let src = e.source().expect("source");
        assert!(src.to_string().contains("denied"));
        assert!(e.to_string().starts_with("/dev/ttyAMA0: "));
        assert!(HalError::new(ErrorKind::Timeout, "x").source().is_none());
    }
}
