//! The systemd notification protocol (`sd_notify(3)`), spoken directly: one datagram of
//! `KEY=value` lines to the socket `NOTIFY_SOCKET` names (a path, or `@name` in the abstract
//! namespace). No libsystemd: the protocol is four lines of documentation and a socket, and the
//! daemon must not need a C library at run time for it.
//!
//! Outside systemd (no `NOTIFY_SOCKET`) every call is a no-op, so the daemon runs the same in a
//! terminal.

use std::io;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// Where to send notifications, and the watchdog interval systemd expects pings within.
pub struct Notifier {
    socket: Option<(UnixDatagram, SocketAddr)>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// From `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` (the watchdog is ours only
    /// when the pid is unset or is this process).
    pub fn from_env() -> io::Result<Self> {
        let socket = match std::env::var_os("NOTIFY_SOCKET") {
            Some(path) if !path.is_empty() => {
                let path = path.to_string_lossy().into_owned();
                let addr = parse_address(&path)?;
                Some((UnixDatagram::unbound()?, addr))
            }
            _ => None,
        };
        let watchdog = watchdog_from(
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            std::process::id(),
        );
        Ok(Self { socket, watchdog })
    }

    /// Nothing is sent anywhere.
    pub fn disabled() -> Self {
        Self {
            socket: None,
            watchdog: None,
        }
    }

    /// Whether a service manager listens.
    pub fn enabled(&self) -> bool {
        self.socket.is_some()
    }

    /// The watchdog timeout systemd set (`WatchdogSec=`), if any.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog
    }

    /// Sends `state` (newline-separated assignments) as one datagram.
    pub fn send(&self, state: &str) -> io::Result<()> {
        match &self.socket {
            Some((sock, addr)) => sock.send_to_addr(state.as_bytes(), addr).map(|_| ()),
            None => Ok(()),
        }
    }

    pub fn ready(&self, status: &str) -> io::Result<()> {
        self.send(&format!("READY=1\nSTATUS={}", one_line(status)))
    }

    pub fn status(&self, status: &str) -> io::Result<()> {
        self.send(&format!("STATUS={}", one_line(status)))
    }

    pub fn watchdog_ping(&self) -> io::Result<()> {
        self.send("WATCHDOG=1")
    }

    /// Before a reload: systemd waits for the next `READY=1`. `MONOTONIC_USEC` is required by
    /// newer systemd to match the reload to the request.
    pub fn reloading(&self) -> io::Result<()> {
        self.send(&format!(
            "RELOADING=1\nMONOTONIC_USEC={}",
            crate::clock::monotonic_ns() / 1000
        ))
    }

    pub fn stopping(&self) -> io::Result<()> {
        self.send("STOPPING=1")
    }
}

/// STATUS= is one line.
fn one_line(s: &str) -> String {
    s.replace('\n', "; ")
}

fn parse_address(path: &str) -> io::Result<SocketAddr> {
    if let Some(name) = path.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        return SocketAddr::from_abstract_name(name.as_bytes());
    }
    if !path.starts_with('/') {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("NOTIFY_SOCKET={path}: expected an absolute path or @name"),
        ));
    }
    SocketAddr::from_pathname(path)
}

fn watchdog_from(usec: Option<&str>, pid: Option<&str>, me: u32) -> Option<Duration> {
    if let Some(pid) = pid {
        if pid.trim().parse::<u32>().ok() != Some(me) {
            return None;
        }
    }
    let us: u64 = usec?.trim().parse().ok()?;
    (us > 0).then(|| Duration::from_micros(us))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn watchdog_is_ours_only_for_our_pid() {
        assert_eq!(
            watchdog_from(Some("3000000"), None, 7),
            Some(Duration::from_secs(3))
        );
        assert_eq!(
            watchdog_from(Some("3000000"), Some("7"), 7),
            Some(Duration::from_secs(3))
        );
        assert_eq!(watchdog_from(Some("3000000"), Some("8"), 7), None);
        assert_eq!(watchdog_from(Some("0"), None, 7), None);
        assert_eq!(watchdog_from(Some("junk"), None, 7), None);
        assert_eq!(watchdog_from(None, None, 7), None);
    }

    #[test]
    fn datagrams_reach_a_bound_socket() {
        let dir = std::env::temp_dir().join(format!("pinhole-notify-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let server = UnixDatagram::bind(&path).unwrap();
        let n = Notifier {
            socket: Some((
                UnixDatagram::unbound().unwrap(),
                parse_address(path.to_str().unwrap()).unwrap(),
            )),
            watchdog: None,
        };
        n.ready("2 cameras\nok").unwrap();
        let mut buf = [0u8; 256];
        let len = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1\nSTATUS=2 cameras; ok");
        n.reloading().unwrap();
        let len = server.recv(&mut buf).unwrap();
        let text = std::str::from_utf8(&buf[..len]).unwrap();
        assert!(text.starts_with("RELOADING=1\nMONOTONIC_USEC="), "{text}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn abstract_and_bad_addresses() {
        assert!(parse_address("@pinhole-test").is_ok());
        assert!(parse_address("relative/path").is_err());
        assert!(Notifier::disabled().send("READY=1").is_ok());
    }
}
