//! Regression: a verb printing into a closed pipe (`kisgmm info | true`, `| head`) panicked at
//! its next `println!` ("failed printing to stdout", exit 101). It now ends as other
//! command-line tools do, by SIGPIPE, with nothing on standard error.
#![cfg(unix)]

use std::os::fd::{FromRawFd, OwnedFd};
use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};

/// A pipe whose reading end is already closed: every write to the other end fails (EPIPE),
/// so the test does not depend on when the child writes.
fn stdout_into_a_closed_pipe() -> Stdio {
    let mut fds = [0; 2];
    // SAFETY: `pipe` fills two fresh descriptors that nothing else owns.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0, "pipe() failed");
    // SAFETY: both descriptors are ours; the reading end is closed once, here.
    let (read, write) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
    drop(read);
    Stdio::from(write)
}

#[test]
fn printing_into_a_closed_stdout_ends_by_sigpipe_not_a_panic() {
    let out = Command::new(env!("CARGO_BIN_EXE_kisgmm"))
        .arg("info")
        .stdin(Stdio::null())
        .stdout(stdout_into_a_closed_pipe())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("panicked"),
        "kisgmm info panicked on a closed stdout:\n{stderr}"
    );
    assert_eq!(
        out.status.signal(),
        Some(libc::SIGPIPE),
        "expected the default end by SIGPIPE, got {:?}; stderr:\n{stderr}",
        out.status
    );
}
