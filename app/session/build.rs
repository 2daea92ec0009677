//! The session's build script: the shared one (libtorch's rpath), then the git commit the
//! code is built from, for the records beside every run (`KISGMM_BUILD_COMMIT`).
#[path = "../../build/torch_rpath.rs"]
mod torch_rpath;

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    Command::new("git")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

fn main() {
    torch_rpath::main();
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=KISGMM_BUILD_COMMIT={commit}");
    // Built again after a commit or a checkout: HEAD, the branch it names, the packed refs
    // (those that exist: cargo reruns a script that names a missing file on every build).
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let dir = Path::new(&dir);
        let branch = git(&["symbolic-ref", "-q", "HEAD"]);
        let watched = [Some("HEAD".to_string()), Some("packed-refs".into()), branch];
        for path in watched.iter().flatten().map(|p| dir.join(p)).filter(|p| p.exists()) {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../../build/torch_rpath.rs");
}
