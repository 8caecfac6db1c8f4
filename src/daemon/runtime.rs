//! What the daemon leaves in its runtime directory for `pinhole reload`: its pid and the
//! answer to the latest reload. `systemctl reload` must wait for the reload it asked for and
//! fail when the daemon refused it; SIGHUP carries no answer, so the daemon writes one here and
//! `pinhole reload` (ExecReload=) reads it. Both run as the unit's user in the same sandbox,
//! where `/run/pinhole` (RuntimeDirectory=) is the one directory both can write and read.
//!
//! Files, each replaced atomically (written under a temporary name, then renamed), so a reader
//! never sees half of one:
//! - `pinhole.pid`: the pid of the daemon that started last (for `pinhole reload` by hand).
//! - `reload.<pid>`: `pid=`, `generation=` (reloads begun, counted from 0 at start), `state=`
//!   (`started`, `reloading`, `applied` or `refused`) and `message=`, one line each. Named by
//!   pid so that two daemons sharing a directory (tests, a second instance) never answer for
//!   each other; removed when the daemon stops.
//!
//! The directory: `$PINHOLE_RUNTIME_DIR`, else the first of systemd's `$RUNTIME_DIRECTORY`
//! (set for ExecStart= and ExecReload= alike), else `/run/pinhole` when it exists, else
//! `$XDG_RUNTIME_DIR/pinhole`, else `/tmp/pinhole-<uid>`.

use std::path::{Path, PathBuf};

/// Where the daemon's runtime files are (see the module doc for the order).
pub fn dir() -> PathBuf {
    if let Some(d) = std::env::var_os("PINHOLE_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        return PathBuf::from(d);
    }
    if let Ok(list) = std::env::var("RUNTIME_DIRECTORY") {
        if let Some(first) = list.split(':').find(|d| !d.is_empty()) {
            return PathBuf::from(first);
        }
    }
    let run = Path::new("/run/pinhole");
    if run.is_dir() {
        return run.to_owned();
    }
    if let Some(x) = std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        return PathBuf::from(x).join("pinhole");
    }
    // SAFETY: getuid has no preconditions and cannot fail.
    PathBuf::from(format!("/tmp/pinhole-{}", unsafe { libc::getuid() }))
}

pub fn pid_file(dir: &Path) -> PathBuf {
    dir.join("pinhole.pid")
}

pub fn reload_file(dir: &Path, pid: u32) -> PathBuf {
    dir.join(format!("reload.{pid}"))
}

/// Where a reload stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReloadState {
    /// No reload yet since the daemon started.
    Started,
    Reloading,
    Applied,
    Refused,
}

impl ReloadState {
    pub fn name(self) -> &'static str {
        match self {
            Self::Started => "started",
            Self::Reloading => "reloading",
            Self::Applied => "applied",
            Self::Refused => "refused",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "started" => Self::Started,
            "reloading" => Self::Reloading,
            "applied" => Self::Applied,
            "refused" => Self::Refused,
            _ => return None,
        })
    }
}

/// The contents of `reload.<pid>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReloadStatus {
    pub pid: u32,
    pub generation: u64,
    pub state: ReloadState,
    pub message: String,
}

impl ReloadStatus {
    pub fn to_text(&self) -> String {
        format!(
            "pid={}\ngeneration={}\nstate={}\nmessage={}\n",
            self.pid,
            self.generation,
            self.state.name(),
            self.message.replace('\n', "; ")
        )
    }

    /// None for anything but a complete file (a reader retries).
    pub fn parse(text: &str) -> Option<Self> {
        let mut pid = None;
        let mut generation = None;
        let mut state = None;
        let mut message = None;
        for line in text.lines() {
            let (k, v) = line.split_once('=')?;
            match k {
                "pid" => pid = v.parse().ok(),
                "generation" => generation = v.parse().ok(),
                "state" => state = ReloadState::parse(v),
                "message" => message = Some(v.to_string()),
                _ => {}
            }
        }
        Some(Self {
            pid: pid?,
            generation: generation?,
            state: state?,
            message: message?,
        })
    }

    pub fn read(path: &Path) -> Option<Self> {
        Self::parse(&std::fs::read_to_string(path).ok()?)
    }
}

/// Writes `text` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The daemon's side: its pid file and reload answers, written as reloads go.
pub struct RuntimeFiles {
    dir: PathBuf,
    pid: u32,
    generation: u64,
}

impl RuntimeFiles {
    /// Makes the directory when missing (outside systemd) and writes the pid file and a
    /// `started` answer. A directory that cannot be written is an error the daemon logs: it
    /// runs on, but `pinhole reload` cannot get its answers.
    pub fn create() -> std::io::Result<Self> {
        let dir = dir();
        std::fs::create_dir_all(&dir)?;
        let me = Self {
            pid: std::process::id(),
            dir,
            generation: 0,
        };
        write_atomic(&pid_file(&me.dir), &format!("{}\n", me.pid))?;
        me.write(ReloadState::Started, "")?;
        Ok(me)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// A reload begins: the next generation, `reloading`.
    pub fn begin(&mut self) -> std::io::Result<u64> {
        self.generation += 1;
        self.write(ReloadState::Reloading, "")?;
        Ok(self.generation)
    }

    /// The answer for the current generation.
    pub fn answer(&self, applied: bool, message: &str) -> std::io::Result<()> {
        let state = if applied {
            ReloadState::Applied
        } else {
            ReloadState::Refused
        };
        self.write(state, message)
    }

    fn write(&self, state: ReloadState, message: &str) -> std::io::Result<()> {
        let st = ReloadStatus {
            pid: self.pid,
            generation: self.generation,
            state,
            message: message.to_string(),
        };
        write_atomic(&reload_file(&self.dir, self.pid), &st.to_text())
    }
}

impl Drop for RuntimeFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(reload_file(&self.dir, self.pid));
        // The pid file only when it is still ours (a newer daemon may have replaced it).
        let pid = pid_file(&self.dir);
        if std::fs::read_to_string(&pid).is_ok_and(|t| t.trim() == self.pid.to_string()) {
            let _ = std::fs::remove_file(pid);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_round_trips_and_partial_files_are_none() {
        let st = ReloadStatus {
            pid: 42,
            generation: 3,
            state: ReloadState::Refused,
            message: "camera a: cannot open\nsecond line".into(),
        };
        let text = st.to_text();
        let back = ReloadStatus::parse(&text).unwrap();
        assert_eq!(back.message, "camera a: cannot open; second line");
        assert_eq!((back.pid, back.generation, back.state), (42, 3, st.state));
        assert_eq!(ReloadStatus::parse("pid=42\ngeneration=3\n"), None);
        assert_eq!(
            ReloadStatus::parse("pid=x\ngeneration=3\nstate=applied\nmessage=\n"),
            None
        );
    }
}
