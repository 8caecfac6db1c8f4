//! `pinhole reload`: asks the running daemon to reload its config and waits for its answer, so
//! that `systemctl reload pinhole` (this is the unit's ExecReload=) returns only once the
//! reload is done and fails when the daemon refused it. SIGHUP alone says nothing back; the
//! daemon answers in its runtime directory (`pinhole::daemon::runtime`): a file with the
//! reload's generation and result, which this command waits for.
//!
//! The daemon: `--pid`, else `$MAINPID` (set by systemd for ExecReload=), else the pid file in
//! the runtime directory.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use pinhole::daemon::runtime::{self, ReloadState, ReloadStatus};

#[derive(clap::Args)]
pub struct Args {
    /// The daemon's pid (default: $MAINPID, else the pid file in the runtime directory).
    #[arg(long)]
    pub pid: Option<u32>,
    /// The daemon's runtime directory (default: $PINHOLE_RUNTIME_DIR, $RUNTIME_DIRECTORY,
    /// /run/pinhole, $XDG_RUNTIME_DIR/pinhole, /tmp/pinhole-UID).
    #[arg(long)]
    pub runtime_dir: Option<PathBuf>,
    /// Seconds to wait for the answer (under systemd's reload timeout, TimeoutStartSec=).
    #[arg(long, default_value_t = 50.0)]
    pub timeout: f64,
}

pub fn run(a: Args) -> Result<()> {
    let dir = a.runtime_dir.clone().unwrap_or_else(runtime::dir);
    let pid = match a.pid {
        Some(p) => p,
        None => match std::env::var("MAINPID")
            .ok()
            .filter(|v| !v.trim().is_empty())
        {
            Some(v) => v
                .trim()
                .parse()
                .with_context(|| format!("MAINPID={v} is not a pid"))?,
            None => {
                let file = runtime::pid_file(&dir);
                let text = std::fs::read_to_string(&file).with_context(|| {
                    format!(
                        "no daemon found: {} cannot be read (is `pinhole run` running? give \
                         --pid, or --runtime-dir where it runs)",
                        file.display()
                    )
                })?;
                text.trim()
                    .parse()
                    .with_context(|| format!("{} holds no pid: {text:?}", file.display()))?
            }
        },
    };
    if pid == 0 || pid > i32::MAX as u32 {
        bail!("{pid} is not a process id");
    }
    if !a.timeout.is_finite() || a.timeout <= 0.0 {
        bail!("--timeout must be a positive number of seconds");
    }
    let file = runtime::reload_file(&dir, pid);
    // Which reload will be ours: the one after the last begun (the daemon takes the signal's
    // flag before it writes `reloading`, so a SIGHUP sent now starts a later one).
    let before = ReloadStatus::read(&file).with_context(|| {
        format!(
            "daemon {pid} has no reload answer file {}: it is not a pinhole daemon, not yet \
             started, or uses another runtime directory (--runtime-dir)",
            file.display()
        )
    })?;
    let ours = before.generation + 1;
    // SAFETY: kill has no memory preconditions; the pid was checked to fit pid_t.
    if unsafe { libc::kill(pid as i32, libc::SIGHUP) } != 0 {
        let e = std::io::Error::last_os_error();
        bail!("cannot signal daemon {pid}: {e}");
    }
    let t0 = Instant::now();
    let timeout = Duration::from_secs_f64(a.timeout);
    loop {
        if let Some(st) = ReloadStatus::read(&file) {
            if st.generation >= ours && st.state != ReloadState::Reloading {
                match st.state {
                    ReloadState::Applied => {
                        println!("reload {} applied: {}", st.generation, st.message);
                        return Ok(());
                    }
                    _ => bail!("reload {} refused: {}", st.generation, st.message),
                }
            }
        } else if !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            bail!("daemon {pid} exited during the reload");
        }
        if t0.elapsed() >= timeout {
            bail!(
                "no answer from daemon {pid} within {:.0} s (reload {ours}); see its log \
                 (journalctl -u pinhole)",
                a.timeout
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
