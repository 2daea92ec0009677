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
    /// Where the rerun toggle's `connect` sends recordings: a viewer's gRPC address (over SSH,
    /// a laptop's viewer through `ssh -R 9876:localhost:9876`).
    #[arg(long, default_value = kisgmm_session::DEFAULT_VIEWER_ADDR)]
    rerun_addr: String,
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
    kisgmm_tui::run(&a.workspace, &project_dir(), &a.rerun_addr)?;
    Ok(())
}

/// What `kisgmm` with no verb opens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrontEnd {
    /// The desktop workbench; where its window cannot open, the terminal one if there is a
    /// terminal.
    Desktop {
        terminal_fallback: bool,
    },
    Terminal,
    /// Neither: say what each would need, and the verbs.
    Neither,
}

/// The desktop workbench where there is a display, the terminal workbench where standard
/// input and output are a terminal, else neither.
pub fn choose_front_end(display: bool, terminal: bool) -> FrontEnd {
    match (display, terminal) {
        (true, terminal_fallback) => FrontEnd::Desktop { terminal_fallback },
        (false, true) => FrontEnd::Terminal,
        (false, false) => FrontEnd::Neither,
    }
}

/// `kisgmm` with no verb: the front-end [`choose_front_end`] picks.
pub fn open_default() -> Result<()> {
    let workspace = PathBuf::from("workspace");
    let tui = TuiArgs {
        workspace: workspace.clone(),
        rerun_addr: kisgmm_session::DEFAULT_VIEWER_ADDR.into(),
    };
    match choose_front_end(display_available(), terminal_available()) {
        FrontEnd::Desktop { terminal_fallback } => match kisgmm_gui::run(&workspace, &project_dir(), None) {
            // DISPLAY set but no server behind it (an SSH session forwarding a dead X11, say).
            Err(kisgmm_gui::Error::Window(why)) if terminal_fallback => {
                eprintln!("kisgmm: cannot open the window ({why}); opening the terminal workbench");
                run_tui(tui)
            }
            r => Ok(r?),
        },
        FrontEnd::Terminal => run_tui(tui),
        FrontEnd::Neither => {
            print_needs();
            Ok(())
        }
    }
}

fn print_needs() {
    println!(
        "kisgmm: no display for the desktop workbench (DISPLAY and WAYLAND_DISPLAY are unset) and no terminal for\n\
         the terminal one (standard input and output are not a terminal; over SSH use ssh -t).\n\
         The scripted headless mode is the verbs and the experiment files; `kisgmm --help` lists them:\n  \
         kisgmm run experiments/table1.toml --quick\n  kisgmm train --config configs/drawer.toml --out runs/drawer\n  \
         kisgmm eval --scene B --policy kis-gmm --run runs/drawer"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_verb_opens_the_window_with_a_display_the_terminal_workbench_in_a_terminal_else_neither() {
        assert_eq!(
            choose_front_end(true, true),
            FrontEnd::Desktop {
                terminal_fallback: true
            }
        );
        assert_eq!(
            choose_front_end(true, false),
            FrontEnd::Desktop {
                terminal_fallback: false
            }
        );
        assert_eq!(choose_front_end(false, true), FrontEnd::Terminal);
        assert_eq!(choose_front_end(false, false), FrontEnd::Neither);
    }
}
