//! Every verb's bad arguments: each case runs the verb as `kisgmm` would and expects the
//! error to name the argument and say what is wrong, with no panic and before any work.
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use clap::Parser;

use crate::{Cli, dispatch};

/// A folder with a synthetic dataset, a scripted drawer dataset and a skill fitted to it,
/// made once for every case.
fn fixture() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("kisgmm-bad-args-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let ok = |args: &[&str]| {
            let cli = Cli::try_parse_from(args).unwrap();
            dispatch(cli.command.unwrap()).unwrap();
        };
        let d = dir.to_str().unwrap();
        ok(&[
            "kisgmm",
            "demos",
            "synth",
            "--out",
            &format!("{d}/synth"),
            "--count",
            "3",
            "--steps",
            "20",
        ]);
        ok(&[
            "kisgmm",
            "demos",
            "record",
            "--skill",
            "drawer",
            "--count",
            "3",
            "--no-images",
            "--out",
            &format!("{d}/drawer"),
        ]);
        ok(&[
            "kisgmm",
            "skill",
            "fit",
            "--demos",
            &format!("{d}/drawer"),
            "--out",
            &format!("{d}/drawer.json"),
        ]);
        dir
    })
}

/// Runs `args` (with `{d}` standing for the fixture folder) and returns the error's text.
fn error_of(args: &str) -> String {
    let d = fixture().to_str().unwrap();
    let argv: Vec<String> = std::iter::once("kisgmm".to_string())
        .chain(args.split_whitespace().map(|a| a.replace("{d}", d)))
        .collect();
    match Cli::try_parse_from(&argv) {
        Err(e) => e.to_string(),
        Ok(cli) => match dispatch(cli.command.unwrap()) {
            Ok(()) => panic!("`{args}` was accepted"),
            Err(e) => format!("{e:#}"),
        },
    }
}

#[test]
fn every_bad_argument_is_an_error_naming_it() {
    let skill = "--skill-file {d}/drawer.json";
    let cases: Vec<(String, &[&str])> = vec![
        // eval
        (format!("eval {skill} --trials 0"), &["trials", "1..=1000000"]),
        (
            format!("eval {skill} --trials 1000000000000"),
            &["trials", "1000000000000", "1..=1000000"],
        ),
        (format!("eval {skill} --start-noise-m=-1"), &["start_noise_m", "-1"]),
        (format!("eval {skill} --start-noise-m NaN"), &["start_noise_m", "NaN"]),
        (format!("eval {skill} --start-noise-m 1000"), &["start_noise_m", "1000"]),
        (
            format!("eval {skill} --ref-point-noise-m inf"),
            &["ref_point_noise_m", "inf"],
        ),
        (
            format!("eval {skill} --skill button"),
            &["drawer.json", "drawer skill, not a button"],
        ),
        (format!("eval {skill} --scene Q"), &["Q.toml"]),
        (format!("eval {skill} --displacement far"), &["displacement", "far"]),
        (
            format!("eval {skill} --yaw-max-deg 60"),
            &["--yaw-max-deg", "60", "[0, 45]"],
        ),
        (format!("eval {skill} --yaw-max-deg NaN"), &["--yaw-max-deg", "NaN"]),
        (
            format!("eval {skill} --anchoring sideways"),
            &["anchoring", "sideways", "point or pose"],
        ),
        (
            format!("eval {skill} --anchoring pose --ref-point demo"),
            &["anchoring", "demos' reference point"],
        ),
        (
            format!("eval {skill} --desk-yaw-deg 30"),
            &["turned by 30 degrees", "robot's base"],
        ),
        (
            "eval --policy sac-gmm --run {d} --checkpoint ../../other-run/checkpoints/best".into(),
            &["checkpoint", "not a path"],
        ),
        ("eval --policy gmm".into(), &["--skill-file"]),
        ("eval --skill-file {d}/absent.json".into(), &["absent.json"]),
        // run
        (
            "run {d}/absent.toml --rerun-trials 2".into(),
            &["rerun_trials", "needs a rerun recording (--rerun)"],
        ),
        (
            "run {d}/absent.toml --rerun {d}/r.rrd --rerun-trials 2000000".into(),
            &["rerun_trials", "2000000", "at most 1000000"],
        ),
        // refine
        (
            "refine --run {d}/run --scene B --out {d}/ref --eval-every 0".into(),
            &["eval_every", "1..="],
        ),
        (
            "refine --run {d}/run --scene B --out {d}/ref --eval-trials 1000000000000".into(),
            &["eval_trials", "1..="],
        ),
        (
            "refine --run {d}/run --scene B --out {d}/ref --episodes 0".into(),
            &["episodes", "1..="],
        ),
        (
            "refine --run {d}/run --scene B --out {d}/ref --checkpoint-every 0".into(),
            &["checkpoint_every", "1..="],
        ),
        // demos
        (
            "demos synth --out {d}/s2 --steps 1000000000000".into(),
            &["steps", "1000000000000"],
        ),
        ("demos synth --out {d}/s2 --steps 1".into(), &["steps", "2..="]),
        ("demos synth --out {d}/s2 --count 0".into(), &["count", "1..="]),
        (
            "demos record --skill drawer --count 0 --out {d}/r2".into(),
            &["count", "1..="],
        ),
        (
            "demos record --skill drawer --count 1000000000 --out {d}/r2".into(),
            &["count", "1..="],
        ),
        (
            "demos record --skill drawer --start-noise-m=-1 --out {d}/r2".into(),
            &["start_noise_m", "-1"],
        ),
        ("demos record --skill drawr --out {d}/r2".into(), &["drawr"]),
        ("demos show {d}/absent".into(), &["absent"]),
        // skill
        (
            "skill fit --demos {d}/synth --out {d}/synth/manifest.toml".into(),
            &["out", "inside the dataset"],
        ),
        (
            "skill fit --demos {d}/synth --out {d}/s.json --restarts 0".into(),
            &["restarts", "1..="],
        ),
        (
            "skill fit --demos {d}/synth --out {d}/s.json --components 0".into(),
            &["components"],
        ),
        ("skill show {d}/absent.json".into(), &["absent.json"]),
        // train and run
        ("train --config {d}/absent.toml --out {d}/t".into(), &["absent.toml"]),
        ("train --resume {d}/absent-run".into(), &["absent-run"]),
        ("run {d}/absent.toml".into(), &["absent.toml"]),
        // layouts
        (
            "layouts random --seed 0 --count 0 --out {d}/l".into(),
            &["--count 0", "1..=500"],
        ),
        (
            "layouts random --seed 0 --count 100000 --out {d}/l".into(),
            &["--count 100000"],
        ),
        (
            format!("layouts map --skill drawer {skill} --trials 0 --out {{d}}/m"),
            &["--trials 0"],
        ),
        (
            format!("layouts map --skill drawer {skill} --step-m 0 --out {{d}}/m"),
            &["--step-m 0"],
        ),
        (
            format!("layouts map --skill drawer {skill} --step-m NaN --out {{d}}/m"),
            &["--step-m NaN"],
        ),
        (
            format!("layouts map --skill button {skill} --out {{d}}/m"),
            &["drawer skill, not a button"],
        ),
        // render
        ("render --scene Q --out {d}/x.png".into(), &["Q.toml"]),
        ("render --camera top --out {d}/x.png".into(), &["top"]),
    ];
    let mut failures = Vec::new();
    for (args, needles) in &cases {
        let err = error_of(args);
        if let Some(n) = needles.iter().find(|n| !err.contains(**n)) {
            failures.push(format!("`{args}`: `{err}` lacks `{n}`"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    // Nothing of the refused work was written.
    let d = fixture();
    for absent in ["s2", "r2", "ref", "l", "m", "x.png", "s.json", "t"] {
        assert!(!d.join(absent).exists(), "{absent} was written by a refused command");
    }
    let _ = std::fs::remove_dir_all(d);
}
