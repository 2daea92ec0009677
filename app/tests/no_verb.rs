//! `kisgmm` with no verb, where there is neither a display nor a terminal (a CI job, a pipe):
//! it opens nothing and says what each workbench would need, and the verbs.
use std::process::{Command, Stdio};

#[test]
fn kisgmm_alone_without_display_or_terminal_prints_what_it_needs_and_the_verbs() {
    let out = Command::new(env!("CARGO_BIN_EXE_kisgmm"))
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    for needed in [
        "no display",
        "DISPLAY",
        "not a terminal",
        "ssh -t",
        "kisgmm run",
        "kisgmm train",
    ] {
        assert!(stdout.contains(needed), "`{needed}` missing from:\n{stdout}");
    }
}
