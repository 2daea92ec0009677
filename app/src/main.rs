//! The kisgmm binary: command-line verbs, the desktop GUI and the SSH terminal UI over the session layer.
//!
//! Every verb that runs work parses its arguments into a session job, follows its events
//! and prints them (`follow`); the engine runs behind the session.
mod bench;
mod demos;
mod follow;
mod gui;
mod layouts;
mod process;
mod quickstart;
mod rerun_args;
mod robot;
mod run;
mod sim;
mod skill;
mod train;

#[cfg(test)]
mod bad_args;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "kisgmm",
    version,
    about = "Robot skill learning with KIS-GMM: demos -> skill -> refinement -> transfer",
    long_about = "Robot skill learning with KIS-GMM: demos -> skill -> refinement -> transfer.\n\nWithout a verb, kisgmm opens the desktop workbench where a display is available (DISPLAY or WAYLAND_DISPLAY set), the terminal workbench where standard input and output are a terminal, and otherwise says what it needs; the verbs below are the scripted headless mode."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Learn a skill from synthetic demos, check it, roll it out and re-anchor it (the main job).
    Quickstart(quickstart::Args),
    /// Fit and inspect skills.
    #[command(subcommand)]
    Skill(skill::Command),
    /// Make and inspect demo datasets.
    #[command(subcommand)]
    Demos(demos::Command),
    /// Benchmarks, one JSON line each with --json.
    #[command(subcommand)]
    Bench(bench::Command),
    /// Success rate of a policy in a simulated scene.
    Eval(sim::EvalArgs),
    /// Refine a trained KIS-GMM run in a target scene, without its ground truth (KEY's pseudo-labels).
    Refine(train::RefineArgs),
    /// Train a skill in its source scene from a config: demos, GMM, SAC-GMM (+ KEY) with checkpoints.
    Train(train::TrainArgs),
    /// Run an experiment of the paper's protocol (experiments/*.toml): train, refine, evaluate, tabulate.
    Run(run::RunArgs),
    /// Rebuild every table and figure of a results folder from its cells, and its report.md.
    Report(run::ReportArgs),
    /// The real Franka robot over the FCI: check the link and limits, record demos by
    /// hand-guiding, evaluate a skill.
    #[command(subcommand)]
    Robot(robot::Command),
    /// Random layouts for generalisation studies, and maps of a skill's success over the desk.
    #[command(subcommand)]
    Layouts(layouts::Command),
    /// Render a camera of a simulated scene to PNG.
    Render(sim::RenderArgs),
    /// What this build links and where networks run.
    Info,
    /// The desktop workbench (egui): record, mark, fit, refine and transfer in a window.
    Gui(gui::GuiArgs),
    /// The terminal workbench (ratatui), for the robot PC over SSH.
    Tui(gui::TuiArgs),
}

fn main() -> std::process::ExitCode {
    process::keep_freed_memory();
    let cli = Cli::parse();
    let Some(command) = cli.command else {
        return finish(gui::open_default());
    };
    if !matches!(command, Command::Gui(_) | Command::Tui(_) | Command::Robot(_)) {
        process::die_quietly_on_closed_stdout();
    }
    finish(dispatch(command))
}

/// Runs one verb.
fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Quickstart(a) => quickstart::run(a),
        Command::Skill(c) => skill::run(c),
        Command::Demos(c) => demos::run(c),
        Command::Bench(c) => bench::run(c),
        Command::Robot(c) => robot::run(c),
        Command::Layouts(c) => layouts::run(c),
        Command::Render(a) => sim::render(a),
        Command::Eval(a) => sim::eval(a),
        Command::Refine(a) => train::refine(a),
        Command::Train(a) => train::train(a),
        Command::Run(a) => run::run(a),
        Command::Report(a) => run::report(a),
        Command::Info => info(),
        Command::Gui(a) => gui::run(a),
        Command::Tui(a) => gui::run_tui(a),
    }
}

fn finish(result: Result<()>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kisgmm: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn info() -> Result<()> {
    println!("kisgmm {}", env!("CARGO_PKG_VERSION"));
    println!("{}", kisgmm_core::torch_summary());
    println!("{}", process::allocator_summary());
    Ok(())
}

/// Creates the folder for a file about to be written.
fn ensure_parent(path: &std::path::Path) -> Result<()> {
    if let Some(p) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(p).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", p.display()))?;
    }
    Ok(())
}
