//! Process-wide settings made once at start, before any verb runs.

/// mimalloc is the process's allocator: Rust's allocations through `#[global_allocator]`, and
/// with its `override` feature the C symbols (`malloc`, `free`, `posix_memalign`, ...) that the
/// binary exports, so libtorch's tensors and every other C library's blocks come from it too.
///
/// glibc's malloc, even tuned as below, cost time in its own code (malloc and free were 4.5%
/// of a full Table 1's samples in `perf`) and in the kernel. Measured on this 2-core machine
/// (release, one thread, 100 episodes of the drawer's KIS-GMM source job with `kisgmm train`,
/// eight runs of each build in rotated order): the training loop took 20.2-21.6 s (median
/// 21.2) against 22.9 (20.8-24.1) on glibc, the whole command 31.0 against 32.7 s (medians),
/// system time 1.2-1.7 against 1.9-2.3 s, peak resident memory 638-645 against 589-610 MB.
/// The curves and the best checkpoint's tensors are the same to the byte: the arithmetic does
/// not change, only where its memory comes from. Measured in the same rotation and not taken:
/// Debian's mimalloc 2.0 preloaded (loop 20.9-22.6 s), mimalloc never returning memory
/// (`MIMALLOC_PURGE_DELAY=-1`: 22.0-22.9 s, 762 MB), tcmalloc (as fast, 765 MB) and jemalloc
/// (no clear gain over glibc in three runs, and the most system time).
/// `--no-default-features` builds the binary on glibc to measure the two again.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The allocator line of `kisgmm info`, checked rather than assumed: a block from glibc's
/// `strdup` is allocated inside glibc, through whichever `malloc` the process's symbols resolve
/// to, which is the one libtorch and the other shared libraries reach too.
pub fn allocator_summary() -> String {
    #[cfg(feature = "mimalloc")]
    {
        let v = mimalloc::version();
        let version = format!("{}.{}.{}", v / 10_000, v / 100 % 100, v % 100);
        if shared_libraries_use_mimalloc() {
            format!("allocator: mimalloc {version}, for the shared libraries' malloc too (libtorch)")
        } else {
            format!(
                "allocator: mimalloc {version} for Rust only; the shared libraries (libtorch) use the system malloc"
            )
        }
    }
    #[cfg(not(feature = "mimalloc"))]
    {
        if cfg!(not(all(target_os = "linux", target_env = "gnu"))) {
            "allocator: the system malloc".to_owned()
        } else if glibc_defaults_asked() {
            "allocator: the system malloc, its default settings (KISGMM_MALLOC=default)".to_owned()
        } else {
            "allocator: the system malloc (glibc: mmap threshold 32 MiB, trim threshold 256 MiB)".to_owned()
        }
    }
}

#[cfg(feature = "mimalloc")]
fn shared_libraries_use_mimalloc() -> bool {
    // SAFETY: strdup copies a NUL-terminated literal into a block that is freed here once
    // looked at; mi_any_heap_contains only reads mimalloc's own maps.
    unsafe {
        let copy = libc::strdup(c"kisgmm".as_ptr());
        if copy.is_null() {
            return false;
        }
        let ours = mimalloc::sys::mi_any_heap_contains(copy.cast_const().cast());
        libc::free(copy.cast());
        ours
    }
}

/// glibc's allocator keeps freed memory for reuse instead of handing it back to the kernel
/// (only in a build without mimalloc, where glibc's malloc serves the process).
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
/// 605 MB, and the curves the same to the bit. The cost is up to 256 MiB of freed heap held
/// per arena. `KISGMM_MALLOC=default` keeps glibc's own settings (to measure the two side by
/// side).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu", not(feature = "mimalloc")))]
    {
        if glibc_defaults_asked() {
            return;
        }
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

/// `KISGMM_MALLOC=default`: leave glibc's allocator at its own settings (read by
/// `keep_freed_memory`, and by `allocator_summary` to report it).
#[cfg(not(feature = "mimalloc"))]
fn glibc_defaults_asked() -> bool {
    std::env::var_os("KISGMM_MALLOC").is_some_and(|v| v == "default")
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
