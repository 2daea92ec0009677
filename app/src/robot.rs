//! `kisgmm robot`: the real Franka over the FCI (franka-rs), with the safety limits of its
//! TOML file: check the connection and limits without moving, record demos by hand-guiding,
//! evaluate a skill grounded at a marked point. Record and eval run as session jobs; the
//! operator's keys are typed as lines (a letter and Enter), which works over SSH.
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use kisgmm_session::{
    DemoInput, JobEvent, JobOutcome, JobSpec, Operator, OperatorKey, RobotEvaluateSpec, RobotRecordSpec, RobotSuccess,
    check_robot, recover_robot,
};

use crate::follow::{follow, line};

#[derive(Subcommand)]
pub enum Command {
    /// Connect, print the robot's state and the limits in force; nothing moves.
    Check {
        #[arg(long)]
        config: PathBuf,
    },
    /// After a reflex: run the robot's automatic error recovery (once what it hit is
    /// cleared) and print its mode before and after; nothing moves.
    Recover {
        #[arg(long)]
        config: PathBuf,
    },
    /// Record demos by hand-guiding: the arm in guiding mode, each demo begun (b) and ended
    /// (e) by the operator, r drops the one being recorded, t marks the reference point where
    /// the hand touches it; appended to the dataset OUT.
    Record(RecordArgs),
    /// Run a GMM skill on the robot, grounded at a marked reference point; every episode is
    /// saved (aborted ones with the reason) under OUT/episodes/.
    Eval(EvalArgs),
}

#[derive(Args)]
pub struct RecordArgs {
    #[arg(long)]
    config: PathBuf,
    /// The skill the demos show (drawer, door, button, or a name of your own).
    #[arg(long)]
    skill: String,
    #[arg(long, default_value_t = 10)]
    count: usize,
    /// The reference point in the robot's base frame (x,y,z, m), if measured beforehand;
    /// otherwise touch it with the hand (t) before the first demo.
    #[arg(long, value_delimiter = ',', num_args = 3)]
    ref_point: Option<Vec<f64>>,
    #[arg(long)]
    out: PathBuf,
}

/// How success is told on the robot.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Success {
    /// The operator types s (success), f (failure) or r (redo) and Enter.
    Operator,
    /// The hand within --reach-tolerance-m of the reference point.
    Reach,
}

#[derive(Args)]
pub struct EvalArgs {
    #[arg(long)]
    config: PathBuf,
    #[arg(long)]
    skill_file: PathBuf,
    /// The reference point in the robot's base frame, marked or measured: x,y,z in metres.
    #[arg(long, value_delimiter = ',', num_args = 3)]
    ref_point: Vec<f64>,
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Standard deviation of the start position per axis (m).
    #[arg(long, default_value_t = 0.01)]
    start_noise_m: f64,
    #[arg(long, value_enum, default_value_t = Success::Operator)]
    success: Success,
    #[arg(long, default_value_t = 0.02)]
    reach_tolerance_m: f64,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Check { config } => check(config),
        Command::Recover { config } => {
            let r = recover_robot(&config).with_context(|| format!("recovering the robot of {}", config.display()))?;
            println!("robot mode {} before, {} now", r.mode_before, r.mode_after);
            Ok(())
        }
        Command::Record(a) => record(a),
        Command::Eval(a) => eval(a),
    }
}

fn point(v: &[f64], flag: &str) -> Result<[f64; 3]> {
    match v {
        [x, y, z] => Ok([*x, *y, *z]),
        _ => bail!("{flag}: give x,y,z"),
    }
}

/// The operator's keys from standard input, one letter per line, for as long as it is open.
pub(crate) fn keys_from_stdin(operator: Operator) {
    std::thread::spawn(move || {
        let mut line = String::new();
        while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
            let key = match line.trim() {
                "b" => Some(OperatorKey::Begin),
                "e" => Some(OperatorKey::End),
                "t" => Some(OperatorKey::Touch),
                "s" => Some(OperatorKey::Success),
                "f" => Some(OperatorKey::Failure),
                "r" => Some(OperatorKey::Redo),
                _ => None,
            };
            if let Some(k) = key {
                operator.press(k);
            }
            line.clear();
        }
    });
}

/// A robot job's events as lines, as its view logs them.
fn show_robot(e: &JobEvent, bar: &indicatif::ProgressBar) {
    match e {
        JobEvent::Robot(r) => line(bar, r.to_string()),
        JobEvent::Log(l) => line(bar, l),
        _ => {}
    }
}

fn check(path: PathBuf) -> Result<()> {
    let r = check_robot(&path).with_context(|| format!("connecting to the robot of {}", path.display()))?;
    let s = &r.state;
    println!("robot at {}: connected", r.config.robot.address);
    println!(
        "  hand at ({:.4}, {:.4}, {:.4}) m, orientation (x, y, z, w) ({:.3}, {:.3}, {:.3}, {:.3})",
        s.pos_m[0], s.pos_m[1], s.pos_m[2], s.quat[0], s.quat[1], s.quat[2], s.quat[3]
    );
    let q: Vec<String> = s.q_rad.iter().map(|x| format!("{x:+.3}")).collect();
    println!("  joints (rad) [{}]", q.join(" "));
    match r.gripper_width_m {
        Some(w) => println!("  gripper width {w:.4} m"),
        None => println!("  no gripper configured"),
    }
    let l = &r.config.safety;
    println!(
        "  workspace [{:.3}, {:.3}] x [{:.3}, {:.3}] x [{:.3}, {:.3}] m; hand speed <= {} m/s, accel <= {} m/s^2, jerk <= {} m/s^3",
        l.workspace_min_m[0],
        l.workspace_max_m[0],
        l.workspace_min_m[1],
        l.workspace_max_m[1],
        l.workspace_min_m[2],
        l.workspace_max_m[2],
        l.max_speed_m_s,
        l.max_accel_m_s2,
        l.max_jerk_m_s3
    );
    println!(
        "  stale command after {} ms, link lost after {} ms; contact force <= {} N; reflex torque {:?}..{:?} Nm, force {:?}..{:?} N",
        l.stale_command_ms,
        l.lost_link_ms,
        l.max_contact_force_n,
        l.reflex.lower_torque_nm,
        l.reflex.upper_torque_nm,
        l.reflex.lower_force_n,
        l.reflex.upper_force_n
    );
    if l.outside_m(s.pos_m) > 0.0 {
        println!("  note: the hand is outside the workspace box; only moves back into it are accepted");
    }
    Ok(())
}

fn record(a: RecordArgs) -> Result<()> {
    let operator = Operator::default();
    let ref_point_in_world = a.ref_point.as_deref().map(|v| point(v, "--ref-point")).transpose()?;
    keys_from_stdin(operator.clone());
    println!("keys (then Enter): t touch the reference point, b begin a demo, e end it, r drop it");
    let outcome = follow(
        JobSpec::RobotRecord(RobotRecordSpec {
            config: a.config,
            skill: a.skill,
            count: a.count,
            out: a.out.clone(),
            ref_point_in_world,
            // Keyboard teleop needs single key presses: the terminal workbench's Robot screen.
            input: DemoInput::Guiding,
            operator,
        }),
        &mut show_robot,
    )?;
    if let JobOutcome::Recorded { summary, .. } = outcome {
        println!(
            "{} demos recorded ({} dropped); {} in {}",
            summary.recorded,
            summary.failures,
            summary.in_dataset,
            a.out.display()
        );
    }
    Ok(())
}

fn eval(a: EvalArgs) -> Result<()> {
    let operator = Operator::default();
    if a.success == Success::Operator {
        keys_from_stdin(operator.clone());
        println!("keys (then Enter) while an episode runs: s success, f failure, r redo");
    }
    let outcome = follow(
        JobSpec::RobotEvaluate(RobotEvaluateSpec {
            config: a.config,
            skill_file: a.skill_file,
            ref_point_in_world: point(&a.ref_point, "--ref-point")?,
            episodes: a.episodes,
            seed: a.seed,
            start_noise_m: a.start_noise_m,
            success: match a.success {
                Success::Operator => RobotSuccess::Operator,
                Success::Reach => RobotSuccess::Reach {
                    tolerance_m: a.reach_tolerance_m,
                },
            },
            out: a.out,
            operator,
        }),
        &mut show_robot,
    )?;
    if let JobOutcome::RobotEvaluated {
        episodes_dir,
        successes,
        failures,
        redone,
    } = outcome
    {
        println!(
            "{successes} of {} episodes succeeded on the robot ({redone} redone); logs in {}",
            successes + failures,
            episodes_dir.display()
        );
    }
    Ok(())
}
