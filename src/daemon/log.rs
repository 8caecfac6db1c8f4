//! The daemon's log: to the journal, with structured fields, when systemd connected stderr to
//! it (`JOURNAL_STREAM` names stderr's device and inode), else one line per message on stderr.
//!
//! Journal entries carry `CAMERA=` and `STAGE=` so that `journalctl -u pinhole CAMERA=front`
//! shows one camera. They are written with the journal's native protocol (datagrams of
//! `FIELD=value` lines to `/run/systemd/journal/socket`), which keeps the fields; writing to the
//! stream would flatten them into the message text.
//!
//! Repeats are summarised: a message with the same key (a bad frame every frame, a camera that
//! stays away) is written the first time, then counted, and written again with the count at
//! most once per `REPEAT_WINDOW`, so a broken camera at 30 fps is a line every half minute, not
//! thirty a second.

use std::collections::HashMap;
use std::io::Write;
use std::os::unix::net::UnixDatagram;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How often a repeating message is written again, with its count.
pub const REPEAT_WINDOW: Duration = Duration::from_secs(30);

/// syslog priorities the journal understands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Error = 3,
    Warning = 4,
    Notice = 5,
    Info = 6,
}

enum Sink {
    Stderr,
    Journal(UnixDatagram),
    /// Tests: every line kept.
    Memory(Mutex<Vec<String>>),
}

struct Repeat {
    since: Instant,
    suppressed: u64,
}

pub struct Log {
    sink: Sink,
    repeats: Mutex<HashMap<String, Repeat>>,
}

impl Log {
    /// The journal when stderr is connected to it, stderr otherwise.
    pub fn from_env() -> Self {
        let sink = match journal_socket() {
            Some(s) => Sink::Journal(s),
            None => Sink::Stderr,
        };
        Self::with(sink)
    }

    pub fn stderr() -> Self {
        Self::with(Sink::Stderr)
    }

    /// A log that keeps its lines (`lines()`), for tests.
    pub fn memory() -> Self {
        Self::with(Sink::Memory(Mutex::new(Vec::new())))
    }

    fn with(sink: Sink) -> Self {
        Self {
            sink,
            repeats: Mutex::new(HashMap::new()),
        }
    }

    pub fn to_journal(&self) -> bool {
        matches!(self.sink, Sink::Journal(_))
    }

    /// What a memory log holds.
    pub fn lines(&self) -> Vec<String> {
        match &self.sink {
            Sink::Memory(m) => m.lock().map(|l| l.clone()).unwrap_or_default(),
            _ => Vec::new(),
        }
    }

    pub fn info(&self, camera: Option<&str>, message: &str) {
        self.write(Level::Info, camera, None, message);
    }

    pub fn warn(&self, camera: Option<&str>, message: &str) {
        self.write(Level::Warning, camera, None, message);
    }

    pub fn error(&self, camera: Option<&str>, message: &str) {
        self.write(Level::Error, camera, None, message);
    }

    /// A message that may repeat: written now if `key` was quiet, else counted and written
    /// with the count once `REPEAT_WINDOW` has passed since it was last written.
    pub fn repeating(
        &self,
        level: Level,
        camera: Option<&str>,
        stage: Option<&str>,
        key: &str,
        message: &str,
    ) {
        self.repeating_at(level, camera, stage, key, message, Instant::now())
    }

    fn repeating_at(
        &self,
        level: Level,
        camera: Option<&str>,
        stage: Option<&str>,
        key: &str,
        message: &str,
        now: Instant,
    ) {
        let full_key = format!("{}/{key}", camera.unwrap_or(""));
        let suppressed = {
            let Ok(mut r) = self.repeats.lock() else {
                return;
            };
            match r.get_mut(&full_key) {
                Some(rep) if now.duration_since(rep.since) < REPEAT_WINDOW => {
                    rep.suppressed += 1;
                    return;
                }
                Some(rep) => {
                    let n = rep.suppressed;
                    rep.since = now;
                    rep.suppressed = 0;
                    n
                }
                None => {
                    // Bounded: keys are per camera and per kind of message, but guard anyway.
                    if r.len() > 1024 {
                        r.clear();
                    }
                    r.insert(
                        full_key,
                        Repeat {
                            since: now,
                            suppressed: 0,
                        },
                    );
                    0
                }
            }
        };
        if suppressed > 0 {
            let secs = REPEAT_WINDOW.as_secs();
            self.write(
                level,
                camera,
                stage,
                &format!("{message} (and {suppressed} more like it in the last {secs} s)"),
            );
        } else {
            self.write(level, camera, stage, message);
        }
    }

    /// Forgets a repeating message (the condition ended), so the next one is written at once.
    pub fn clear_repeat(&self, camera: Option<&str>, key: &str) {
        let full_key = format!("{}/{key}", camera.unwrap_or(""));
        if let Ok(mut r) = self.repeats.lock() {
            r.remove(&full_key);
        }
    }

    pub fn write(&self, level: Level, camera: Option<&str>, stage: Option<&str>, message: &str) {
        match &self.sink {
            Sink::Stderr => {
                let mut line = String::from("pinhole: ");
                if let Some(c) = camera {
                    line.push_str(c);
                    line.push_str(": ");
                }
                if level == Level::Error {
                    line.push_str("error: ");
                } else if level == Level::Warning {
                    line.push_str("warning: ");
                }
                line.push_str(message);
                line.push('\n');
                let _ = std::io::stderr().lock().write_all(line.as_bytes());
            }
            Sink::Memory(m) => {
                if let Ok(mut l) = m.lock() {
                    l.push(format!(
                        "{}|{}|{}|{}",
                        level as u8,
                        camera.unwrap_or(""),
                        stage.unwrap_or(""),
                        message
                    ));
                }
            }
            Sink::Journal(sock) => {
                let text = match camera {
                    Some(c) => format!("{c}: {message}"),
                    None => message.to_string(),
                };
                let mut entry = Vec::with_capacity(text.len() + 128);
                field(&mut entry, "MESSAGE", &text);
                field(&mut entry, "PRIORITY", &(level as u8).to_string());
                field(&mut entry, "SYSLOG_IDENTIFIER", "pinhole");
                if let Some(c) = camera {
                    field(&mut entry, "CAMERA", c);
                }
                if let Some(s) = stage {
                    field(&mut entry, "STAGE", s);
                }
                if sock.send_to(&entry, "/run/systemd/journal/socket").is_err() {
                    // The journal went away: the line still goes somewhere (stderr is the
                    // journal's stream, so it ends up there without the fields).
                    let _ = writeln!(std::io::stderr(), "pinhole: {text}");
                }
            }
        }
    }
}

/// One field in the journal's native format: `NAME=value\n`, or for a value with a newline
/// `NAME\n` + little-endian u64 length + value + `\n`.
fn field(out: &mut Vec<u8>, name: &str, value: &str) {
    if value.contains('\n') {
        out.extend_from_slice(name.as_bytes());
        out.push(b'\n');
        out.extend_from_slice(&(value.len() as u64).to_le_bytes());
        out.extend_from_slice(value.as_bytes());
        out.push(b'\n');
    } else {
        out.extend_from_slice(name.as_bytes());
        out.push(b'=');
        out.extend_from_slice(value.as_bytes());
        out.push(b'\n');
    }
}

/// A socket to the journal when `JOURNAL_STREAM` (`device:inode`) is our stderr.
fn journal_socket() -> Option<UnixDatagram> {
    let stream = std::env::var("JOURNAL_STREAM").ok()?;
    if !stream_is_stderr(&stream) {
        return None;
    }
    let sock = UnixDatagram::unbound().ok()?;
    std::path::Path::new("/run/systemd/journal/socket")
        .exists()
        .then_some(sock)
}

/// Whether `device:inode` names what fd 2 is (the variable is inherited by children whose
/// stderr was redirected, so it alone does not say).
fn stream_is_stderr(stream: &str) -> bool {
    let Some((dev, ino)) = stream.split_once(':') else {
        return false;
    };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
        return false;
    };
    // SAFETY: fstat on fd 2 writes into a zeroed, properly sized stat buffer.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    if unsafe { libc::fstat(2, &mut st) } != 0 {
        return false;
    }
    st.st_dev == dev && st.st_ino == ino
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn native_fields_and_binary_values() {
        let mut out = Vec::new();
        field(&mut out, "MESSAGE", "one line");
        assert_eq!(out, b"MESSAGE=one line\n");
        out.clear();
        field(&mut out, "MESSAGE", "a\nb");
        let mut want = b"MESSAGE\n".to_vec();
        want.extend_from_slice(&3u64.to_le_bytes());
        want.extend_from_slice(b"a\nb\n");
        assert_eq!(out, want);
    }

    #[test]
    fn a_repeating_message_is_written_once_then_with_a_count() {
        let log = Log::memory();
        let t0 = Instant::now();
        for i in 0..90u64 {
            // 30 a second for three seconds.
            let now = t0 + Duration::from_millis(i * 33);
            log.repeating_at(Level::Warning, Some("cam0"), None, "bad", "bad frame", now);
        }
        assert_eq!(log.lines().len(), 1);
        let later = t0 + REPEAT_WINDOW + Duration::from_secs(1);
        log.repeating_at(
            Level::Warning,
            Some("cam0"),
            None,
            "bad",
            "bad frame",
            later,
        );
        let lines = log.lines();
        assert_eq!(lines.len(), 2);
        assert!(lines[1].contains("and 89 more"), "{lines:?}");
        // Another camera's repeats are its own.
        log.repeating_at(
            Level::Warning,
            Some("cam1"),
            None,
            "bad",
            "bad frame",
            later,
        );
        assert_eq!(log.lines().len(), 3);
        // Cleared: the next one is written at once.
        log.clear_repeat(Some("cam0"), "bad");
        log.repeating_at(
            Level::Warning,
            Some("cam0"),
            None,
            "bad",
            "bad frame",
            later,
        );
        assert_eq!(log.lines().len(), 4);
    }

    #[test]
    fn journal_only_when_stderr_is_the_journal_stream() {
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        assert_eq!(unsafe { libc::fstat(2, &mut st) }, 0);
        assert!(stream_is_stderr(&format!("{}:{}", st.st_dev, st.st_ino)));
        assert!(!stream_is_stderr(&format!(
            "{}:{}",
            st.st_dev,
            st.st_ino + 1
        )));
        assert!(!stream_is_stderr("garbage"));
        assert!(!stream_is_stderr("1:x"));
    }
}
