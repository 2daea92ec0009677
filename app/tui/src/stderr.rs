//! The process's standard error while the workbench owns the screen. Whatever a library
//! writes there (libfranka's "Running kernel does not have realtime capabilities." when a
//! robot job connects, say) would otherwise land in the middle of the alternate screen and
//! stay there until the next full redraw. Here fd 2 goes into a pipe; a thread appends every
//! line to a log file in the workspace and hands it to the loop, which shows it on the status
//! line. The terminal's own stderr comes back on exit and, before its message is printed, on
//! a panic of the UI thread.
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::os::fd::{FromRawFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::mpsc;

/// Standard error redirected into the workspace's log while it lives.
pub struct StderrCapture {
    /// A copy of the terminal's stderr, put back on fd 2 by [`StderrCapture::restore`].
    saved: RawFd,
    lines: mpsc::Receiver<String>,
    log: PathBuf,
}

/// Puts the descriptor `saved` back on fd 2 (idempotent; safe in a panic hook).
pub fn restore_stderr(saved: RawFd) {
    // SAFETY: dup2 on descriptors this process owns; `saved` stays open until the capture
    // is dropped, after the last restore.
    unsafe {
        libc::dup2(saved, libc::STDERR_FILENO);
    }
}

fn last_os_error(what: &str) -> std::io::Error {
    let e = std::io::Error::last_os_error();
    std::io::Error::new(e.kind(), format!("{what}: {e}"))
}

impl StderrCapture {
    /// Sends fd 2 to `log` (appended; its folder made) and to [`StderrCapture::lines`].
    pub fn start(log: &Path) -> std::io::Result<StderrCapture> {
        if let Some(dir) = log.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let mut file = OpenOptions::new().create(true).append(true).open(log)?;
        let mut fds = [0 as RawFd; 2];
        // SAFETY: pipe writes two new descriptors into the array it is given.
        if unsafe { libc::pipe(fds.as_mut_ptr()) } != 0 {
            return Err(last_os_error("pipe"));
        }
        let [read_end, write_end] = fds;
        // SAFETY: read_end is a fresh descriptor owned from here on by the File.
        let reader = unsafe { File::from_raw_fd(read_end) };
        // Neither the read end nor the terminal's copy goes to a child (a viewer the
        // workbench starts): one holding the read end would keep the pipe open after the
        // workbench has gone. fd 2 itself, the write end, is inherited as stderr is.
        // SAFETY: fcntl on descriptors this process owns; on failure the fresh ones are
        // closed again.
        let saved = unsafe {
            libc::fcntl(read_end, libc::F_SETFD, libc::FD_CLOEXEC);
            libc::fcntl(libc::STDERR_FILENO, libc::F_DUPFD_CLOEXEC, 3)
        };
        if saved < 0 {
            let e = last_os_error("dup(2)");
            unsafe { libc::close(write_end) };
            return Err(e);
        }
        if unsafe { libc::dup2(write_end, libc::STDERR_FILENO) } < 0 {
            let e = last_os_error("dup2");
            unsafe {
                libc::close(write_end);
                libc::close(saved);
            }
            return Err(e);
        }
        // fd 2 holds the pipe's write end now: once the terminal's stderr is back on fd 2
        // nothing holds it, and the reader sees the end of the pipe.
        unsafe { libc::close(write_end) };
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            // Bytes, not UTF-8 lines: a reader that stopped at a stray byte would leave fd 2
            // a pipe nobody reads, and the next `eprintln!` (franka-rs reports a reflex so)
            // would panic on the broken pipe.
            let mut reader = BufReader::new(reader);
            let mut buf = Vec::new();
            loop {
                buf.clear();
                match reader.read_until(b'\n', &mut buf) {
                    Ok(0) => break,
                    Ok(_) => {}
                    Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                    Err(_) => break,
                }
                let line = String::from_utf8_lossy(&buf);
                let line = line.trim_end_matches(['\n', '\r']).to_string();
                // The log is what is left of a line the screen showed for a moment; a write
                // that fails loses it there only, the status line still shows it.
                let _ = writeln!(file, "{line}").and_then(|()| file.flush());
                // Once nobody reads the channel, the loop still drains the pipe so that
                // writers never block.
                let _ = tx.send(line);
            }
        });
        Ok(StderrCapture {
            saved,
            lines,
            log: log.to_path_buf(),
        })
    }

    /// The descriptor [`restore_stderr`] puts back.
    pub fn saved(&self) -> RawFd {
        self.saved
    }

    /// The log file the lines go to.
    pub fn log(&self) -> &Path {
        &self.log
    }

    /// The lines written since the last call.
    pub fn lines(&self) -> Vec<String> {
        self.lines.try_iter().collect()
    }

    /// The terminal's stderr back on fd 2.
    pub fn restore(&self) {
        restore_stderr(self.saved);
    }

    /// The terminal's stderr back, and the lines not yet taken, those still in the pipe
    /// included: with fd 2 back nothing holds the pipe's write end, so the reader drains it
    /// and ends (waited for up to `wait`, should a child still hold it).
    pub fn finish(self, wait: std::time::Duration) -> Vec<String> {
        self.restore();
        let deadline = std::time::Instant::now() + wait;
        let mut lines = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => lines.push(line),
                Err(_) => break,
            }
        }
        lines
    }
}

impl Drop for StderrCapture {
    fn drop(&mut self) {
        self.restore();
        // SAFETY: `saved` is ours and no restore can follow the drop.
        unsafe { libc::close(self.saved) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stderr_identity() -> (u64, u64) {
        // SAFETY: fstat fills the struct it is given.
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        assert_eq!(unsafe { libc::fstat(libc::STDERR_FILENO, &mut st) }, 0);
        (st.st_dev as u64, st.st_ino as u64)
    }

    #[test]
    fn what_a_library_writes_to_stderr_goes_to_the_log_and_the_lines_and_the_terminals_stderr_comes_back() {
        let before = stderr_identity();
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("logs/tui-stderr.log");
        let capture = StderrCapture::start(&log).unwrap();
        assert_ne!(stderr_identity(), before, "fd 2 is the pipe now");
        // As a C library writes it: straight to fd 2, not through Rust's stderr; a stray
        // byte that is not UTF-8 first, which must not stop the reader.
        let stray = b"\xff\xfe latin-1 \xe9\n";
        // SAFETY: writes a buffer of its length to fd 2.
        assert_eq!(
            unsafe { libc::write(libc::STDERR_FILENO, stray.as_ptr().cast(), stray.len()) },
            stray.len() as isize
        );
        let msg = b"libfranka: Running kernel does not have realtime capabilities.\n";
        // SAFETY: writes a buffer of its length to fd 2.
        let n = unsafe { libc::write(libc::STDERR_FILENO, msg.as_ptr().cast(), msg.len()) };
        assert_eq!(n, msg.len() as isize);
        // Other tests of this process may write to fd 2 meanwhile: look for the line among
        // whatever came.
        let line = "libfranka: Running kernel does not have realtime capabilities.";
        let mut got = Vec::new();
        let start = std::time::Instant::now();
        while !got.iter().any(|l: &String| l == line) && start.elapsed() < std::time::Duration::from_secs(5) {
            got.extend(capture.lines());
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(got.iter().any(|l| l == line), "lines: {got:?}");
        assert!(
            got.iter().any(|l| l == "\u{fffd}\u{fffd} latin-1 \u{fffd}"),
            "lines: {got:?}"
        );
        let logged = std::fs::read_to_string(&log).unwrap();
        assert!(logged.lines().any(|l| l == line), "log: {logged:?}");
        capture.restore();
        assert_eq!(stderr_identity(), before, "a panic's restore puts the terminal's back");
        drop(capture);
        assert_eq!(stderr_identity(), before);

        // A line written just before the workbench quits is not lost: finish drains the pipe.
        let capture = StderrCapture::start(&log).unwrap();
        let last = b"the last words\n";
        // SAFETY: writes a buffer of its length to fd 2.
        assert_eq!(
            unsafe { libc::write(libc::STDERR_FILENO, last.as_ptr().cast(), last.len()) },
            last.len() as isize
        );
        let late = capture.finish(std::time::Duration::from_secs(5));
        assert!(late.iter().any(|l| l == "the last words"), "{late:?}");
        assert_eq!(stderr_identity(), before);
    }
}
