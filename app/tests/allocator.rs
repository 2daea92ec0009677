//! The binary's allocator serves the shared libraries too: mimalloc's `override` exports
//! `malloc` and its kin from the executable, and libtorch's and glibc's calls resolve to them.
//! Were the linker to stop exporting them (a change of linker, flags or crate version), Rust's
//! allocations would still use mimalloc while libtorch silently went back to glibc's malloc,
//! losing the speed that process.rs measures; `kisgmm info` checks it at run time.
#![cfg(feature = "mimalloc")]

use std::process::Command;

#[test]
fn shared_libraries_allocate_from_mimalloc_in_the_binary() {
    let out = Command::new(env!("CARGO_BIN_EXE_kisgmm")).arg("info").output().unwrap();
    assert!(
        out.status.success(),
        "kisgmm info failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with("allocator: "))
        .unwrap_or_else(|| panic!("no allocator line in kisgmm info:\n{stdout}"));
    assert!(line.starts_with("allocator: mimalloc 3."), "{line}");
    assert!(
        line.ends_with("for the shared libraries' malloc too (libtorch)"),
        "{line}"
    );
}
