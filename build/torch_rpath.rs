//! Shared build script of every kisgmm crate: bakes the libtorch folder into the rpath of the
//! binaries and tests so they find libtorch at run time without LD_LIBRARY_PATH, and keeps
//! libtorch_cuda linked (when the install has it) so CUDA is used where a GPU is present.
use std::path::PathBuf;

pub fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Some(libtorch) = std::env::var_os("LIBTORCH") else {
        return;
    };
    let libtorch = PathBuf::from(libtorch);
    println!("cargo:rerun-if-changed={}", libtorch.display());
    // Resolve the `.libtorch` link so the rpath names the cache itself.
    let lib = std::fs::canonicalize(libtorch.join("lib")).unwrap_or_else(|_| libtorch.join("lib"));
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    if lib.join("libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
    }
}
