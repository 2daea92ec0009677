//! Process-wide settings made once at start, before any verb runs.

/// glibc's allocator keeps freed memory for reuse instead of handing it back to the kernel.
///
/// By default glibc serves blocks above a threshold (128 KiB, raised as such blocks are freed)
/// straight from `mmap` and returns the top of its heap once 128 KiB of it are free, so
/// libtorch's per-step tensors (a KEY batch of 32 RGB-D frames is 3.6 MB, its activations
/// 7 MB) came from fresh pages every step: each page zeroed and faulted in again. Measured on
/// this 2-core machine (release, one thread, three runs each, interleaved): a KEY training step
/// on 32 frames (`kisgmm bench key`) 59.1 / 59.6 / 62.5 ms with glibc's settings, 40.8 / 39.6 /
/// 37.0 ms with the heap kept (mmap threshold 32 MiB, trim threshold 256 MiB); 100 episodes of
/// the drawer's KIS-GMM source job (`kisgmm train`, two runs each) 52.6 / 54.0 s against 47.3 /
/// 47.5 s, kernel time 6.4 / 8.6 s against 2.6 / 2.9 s, peak resident memory 591 against
/// 605 MB, and the curves the same to the bit (the arithmetic does not change, only where
/// its memory comes from). The cost is up to 256 MiB of freed heap held per arena.
/// `KISGMM_MALLOC=default` keeps glibc's own settings (to measure the two side by side).
pub fn keep_freed_memory() {
    if std::env::var_os("KISGMM_MALLOC").is_some_and(|v| v == "default") {
        return;
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MMAP_THRESHOLD_BYTES: libc::c_int = 32 << 20;
        const TRIM_THRESHOLD_BYTES: libc::c_int = 256 << 20;
        // SAFETY: mallopt only changes the allocator's parameters (under its own locks).
        let ok = unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
        };
        if !ok {
            // Only speed is at stake: say so and go on with glibc's defaults.
            eprintln!("kisgmm: warning: glibc refused the allocator settings (mallopt); running with its defaults");
        }
    }
}

/// A closed standard output (`kisgmm ... | head`) ends the process quietly, as it does for
/// other command-line tools, instead of a panic at the next print (Rust ignores SIGPIPE, so
/// each `println!` then fails). Not for the workbenches and the robot: a window, a terminal
/// UI and a robot episode end through their own shutdown, never by a signal from a pipe.
pub fn die_quietly_on_closed_stdout() {
    #[cfg(unix)]
    {
        // SAFETY: restores the default disposition of one signal, before other threads exist.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
}
