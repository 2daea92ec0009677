//! `kisgmm gui` and `kisgmm tui`, and what `kisgmm` alone opens.
use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;

#[derive(Parser)]
pub struct GuiArgs {
    /// The workspace folder: datasets/, skills/, runs/, results/ (created if needed).
    #[arg(long, default_value = "workspace")]
    workspace: PathBuf,
    /// Walk through every panel in use, save a screenshot of each into this folder, close.
    #[arg(long)]
    tour: Option<PathBuf>,
}

/// The kisgmm checkout whose configs, experiments and layouts the workbench offers: the
/// current folder where it has them, else the one this binary was built in.
pub fn project_dir() -> PathBuf {
    let here = PathBuf::from(".");
    if here.join("configs").is_dir() && here.join("experiments").is_dir() {
        here
    } else {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
    }
}

/// Whether a graphical display is there to open a window on.
pub fn display_available() -> bool {
    ["DISPLAY", "WAYLAND_DISPLAY"]
        .iter()
        .any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}

pub fn run(a: GuiArgs) -> Result<()> {
    if !display_available() {
        anyhow::bail!(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset): over SSH use the verbs, or run under Xvfb (xvfb-run kisgmm gui)"
        );
    }
    kisgmm_gui::run(&a.workspace, &project_dir(), a.tour)?;
    Ok(())
}

#[derive(Parser)]
pub struct TuiArgs {
    /// The workspace folder: datasets/, skills/, runs/, results/ (created if needed).
    #[arg(long, default_value = "workspace")]
    workspace: PathBuf,
}

/// Whether standard input and output are a terminal (an SSH session's, say).
pub fn terminal_available() -> bool {
    use std::io::IsTerminal;
    std::io::stdin().is_terminal() && std::io::stdout().is_terminal()
}

pub fn run_tui(a: TuiArgs) -> Result<()> {
    if !terminal_available() {
        anyhow::bail!("standard input and output are not a terminal: the terminal workbench needs one (ssh -t)");
    }
    kisgmm_tui::run(&a.workspace, &project_dir())?;
    Ok(())
}

/// `kisgmm` with no verb: the desktop workbench where there is a display, the terminal
/// workbench where standard input and output are a terminal, else what it would need and
/// the verbs.
pub fn open_default() -> Result<()> {
    if display_available() {
        return run(GuiArgs {
            workspace: PathBuf::from("workspace"),
            tour: None,
        });
    }
    if terminal_available() {
        return run_tui(TuiArgs {
            workspace: PathBuf::from("workspace"),
        });
    }
    println!(
        "kisgmm: no display for the desktop workbench (DISPLAY and WAYLAND_DISPLAY are unset) and no terminal for\n\
         the terminal one (standard input and output are not a terminal; over SSH use ssh -t).\n\
         The scripted headless mode is the verbs and the experiment files; `kisgmm --help` lists them:\n  \
         kisgmm run experiments/table1.toml --quick\n  kisgmm train --config configs/drawer.toml --out runs/drawer\n  \
         kisgmm eval --scene B --policy kis-gmm --run runs/drawer"
    );
    Ok(())
}
