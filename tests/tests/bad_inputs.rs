//! The bad-input corpus over every file format: each case is one edit of a valid file and the
//! exact key its error must name, with a word of the problem; then property tests that feed
//! the loaders random bytes, truncations and field values and expect a clean error (never a
//! panic, never an allocation the size of a typo). The verbs' arguments have their table in
//! the binary's own tests (app/src/bad_args.rs).
use std::path::{Path, PathBuf};
use std::sync::Arc;

use kisgmm_core::{
    CancelToken, DatasetWriter, DemoDataset, Error, ExperimentConfig, JobConfig, MANIFEST_FILE, NpyArray, NpyData,
    Protocol, Skill, read_npz_file, write_npz_file,
};
use kisgmm_sims::{Layout, SimWorkbench};
use kisgmm_tests::{demos_with_images, job_config_text, tiny_experiment};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One edit of a valid file: `from` replaced by `to` (appended where `from` is empty), and the
/// key the error must name and a word its problem must hold.
struct Case {
    from: &'static str,
    to: &'static str,
    key: &'static str,
    needle: &'static str,
}

const fn case(from: &'static str, to: &'static str, key: &'static str, needle: &'static str) -> Case {
    Case { from, to, key, needle }
}

fn edited(text: &str, c: &Case) -> String {
    if c.from.is_empty() {
        return format!("{text}\n{}\n", c.to);
    }
    assert!(
        text.contains(c.from),
        "the case's anchor `{}` is not in the file",
        c.from
    );
    text.replacen(c.from, c.to, 1)
}

/// Runs every case through `load` (the edited text written to `path`) and collects the cases
/// whose error does not name `path`, the key and the needle.
fn run_cases(base: &str, path: &Path, cases: &[Case], load: &dyn Fn(&Path) -> Result<(), (PathBuf, String, String)>) {
    let mut failures = Vec::new();
    for c in cases {
        std::fs::write(path, edited(base, c)).unwrap();
        match load(path) {
            Ok(()) => failures.push(format!("`{}` -> `{}` was accepted", c.from, c.to)),
            Err((p, key, problem)) => {
                if p != path || key != c.key || !problem.contains(c.needle) {
                    failures.push(format!(
                        "`{}` -> `{}`: got {}: `{key}`: {problem}; expected `{}` with `{}`",
                        c.from,
                        c.to,
                        p.display(),
                        c.key,
                        c.needle
                    ));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

/// The file, key and problem of a core error (a panic for any other kind of error).
fn core_parts(e: Error) -> (PathBuf, String, String) {
    match e {
        Error::Invalid { path, field, problem } => (path, field, problem),
        other => panic!("expected an error naming a file and a key, got: {other}"),
    }
}

fn sim_parts(e: kisgmm_sims::Error) -> (PathBuf, String, String) {
    match e {
        kisgmm_sims::Error::Layout { path, key, problem } => (path, key, problem),
        other => panic!("expected an error naming a layout file and a key, got: {other}"),
    }
}

#[test]
fn job_configs() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        case("episodes = 4", "episodes = 0", "train.episodes", "1..="),
        case("episodes = 4", "episodes = 100000000000", "train.episodes", "1..="),
        case("episodes = 4", "episodes = \"fast\"", "train.episodes", "invalid type"),
        case("eval_every = 2", "eval_every = 0", "train.eval_every", "positive"),
        case(
            "eval_trials = 2",
            "eval_trials = 1000000000000",
            "train.eval_trials",
            "1..=1000000",
        ),
        case(
            "eval_trials = 2",
            "eval_trials = 1e12",
            "train.eval_trials",
            "invalid type",
        ),
        case(
            "checkpoint_every = 2",
            "checkpoint_every = 0",
            "train.checkpoint_every",
            "positive",
        ),
        case(
            "[train.sacgmm]",
            "[train.sacgmm]\ndecisions = 0",
            "train.sacgmm.decisions",
            "1..=",
        ),
        case(
            "[train.sacgmm]",
            "[train.sacgmm]\nsteps_per_decision = 0",
            "train.sacgmm.steps_per_decision",
            "1..=",
        ),
        case(
            "[train.sacgmm]",
            "[train.sacgmm]\nwarmup_std = -1.0",
            "train.sacgmm.warmup_std",
            "negative",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\nreplay_capacity = 4000000000000000000",
            "train.sacgmm.sac.replay_capacity",
            "1..=",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\nreplay_capacity = 1000000000000",
            "train.sacgmm.sac.replay_capacity",
            "1..=",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\nactor_lr = -0.001",
            "train.sacgmm.sac.actor_lr",
            "positive",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\ncritic_lr = 0.0",
            "train.sacgmm.sac.critic_lr",
            "positive",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\nactor_lr = inf",
            "train.sacgmm.sac.actor_lr",
            "finite",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\ngamma = 2.0",
            "train.sacgmm.sac.gamma",
            "[0, 1]",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\nalpha = { mode = \"auto\", initial = 0.1, lr = -0.001 }",
            "train.sacgmm.sac.alpha.lr",
            "positive",
        ),
        case(
            "hidden = [16]",
            "hidden = [16]\nalpha = { mode = \"fixed\", alpha = 0.0 }",
            "train.sacgmm.sac.alpha.alpha",
            "positive",
        ),
        case("hidden = [16]", "hidden = [0]", "train.sacgmm.sac.hidden", "layers"),
        case(
            "hidden = [16]",
            "hidden = [\n  16,\n  -16,\n]",
            "train.sacgmm.sac.hidden",
            "invalid value",
        ),
        case(
            "hidden = [16]\nbatch_size = 4",
            "hidden = [16]\nbatch_size = 0",
            "train.sacgmm.sac.batch_size",
            "1..=",
        ),
        case(
            "",
            "[train.sacgmm.delta]\nmean_range = -1.0",
            "train.sacgmm.delta.mean_range",
            "negative",
        ),
        case(
            "channels = [8, 8]",
            "channels = [8, 8]\nocclusion_prob = 2.0",
            "train.key.detector.occlusion_prob",
            "[0, 1]",
        ),
        case(
            "channels = [8, 8]",
            "channels = [8, 8]\nlr = 0.0",
            "train.key.detector.lr",
            "positive",
        ),
        case(
            "frame_capacity = 10",
            "frame_capacity = 0",
            "train.key.frame_capacity",
            "1..=",
        ),
        case(
            "[train.encoder]",
            "[train.encoder]\nlr = nan",
            "train.encoder.lr",
            "positive",
        ),
        case("count = 3", "count = 0", "demos.count", "positive"),
        case(
            "components = \"2\"",
            "components = \"zero\"",
            "demos.components",
            "zero",
        ),
        case("seed = 0", "seed = \"x\"", "demos.seed", "invalid type"),
        case(
            "method = \"kis-gmm\"",
            "method = \"kis-gmm\"\npace = 3",
            "train.pace",
            "unknown field",
        ),
        case("skill = \"button\"", "skill = \"buton\"", "skill", "buton"),
    ];
    let path = dir.path().join("job.toml");
    run_cases(job_config_text(), &path, &cases, &|p| {
        JobConfig::load(p).map(drop).map_err(core_parts)
    });
}

#[test]
fn experiment_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = tiny_experiment(dir.path());
    let base = std::fs::read_to_string(&path).unwrap();
    let cases = [
        case("trials = 3", "trials = 0", "trials", "1..="),
        case("trials = 3", "trials = 1000000000000", "trials", "1..="),
        case("", "[quick]\ntrials = 0", "quick.trials", "1..="),
        case("", "[quick]\neval_trials = 0", "quick.eval_trials", "1..="),
        case("", "[quick]\nseeds = []", "quick.seeds", "no seed"),
        case("", "[quick]\nskills = [\"door\"]", "quick.skills", "door"),
        case("", "[quick]\ntarget_episodes = 0", "quick.target_episodes", "positive"),
        case("curves = [\"B\"]", "curves = [\"Z\"]", "curves", "Z"),
        case("eval_every = 1", "eval_every = 0", "target.eval_every", "positive"),
        case(
            "eval_trials = 2",
            "eval_trials = 1000000000",
            "target.eval_trials",
            "1..=",
        ),
        case("models = [", "models = [\n  \"bogus\",\n  ", "models", "bogus"),
        case("seeds = [0]", "seeds = []", "seeds", "no seed"),
        case(
            "source_configs = \"configs\"",
            "source_configs = \"elsewhere\"",
            "source_configs",
            "elsewhere",
        ),
    ];
    run_cases(&base, &path, &cases, &|p| {
        ExperimentConfig::load(p).map(drop).map_err(core_parts)
    });
}

/// A scene that does not exist is refused before any stage runs (the run folder holds no
/// stage's work), not when a stage first reaches it.
#[test]
fn an_experiment_naming_an_unknown_scene_is_refused_before_any_stage() {
    let dir = tempfile::tempdir().unwrap();
    let path = tiny_experiment(dir.path());
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("scenes = [\"A\", \"B\"]", "scenes = [\"A\", \"Q\"]");
    std::fs::write(&path, text.replace("curves = [\"B\"]", "curves = []")).unwrap();
    let cfg = ExperimentConfig::load(&path).unwrap();
    let out = dir.path().join("out");
    let protocol = Protocol::new(cfg, false, Arc::new(SimWorkbench::default()), &out);
    let mut events = 0;
    let err = protocol
        .run(None, &CancelToken::new(), &mut |_| events += 1)
        .unwrap_err();
    assert_eq!(err.field(), Some("scenes"), "{err}");
    assert!(err.to_string().contains("`Q`"), "{err}");
    assert_eq!(events, 0, "no stage was planned or started");
    assert!(!out.join("work").exists(), "no stage's work was written");
}

#[test]
fn layouts() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(kisgmm_sims::layouts_dir().join("A.toml")).unwrap();
    let cases = [
        case(
            "background = [0.62, 0.70, 0.80]",
            "background = [5.0, 0.7, 0.8]",
            "lighting.background",
            "[0, 1]",
        ),
        case(
            "led_on_color = [1.0, 0.9, 0.2]",
            "led_on_color = [3.0, 0.9, 0.2]",
            "button.led_on_color",
            "[0, 1]",
        ),
        case(
            "intensity = 0.8",
            "intensity = -0.8",
            "lighting.lights[0].intensity",
            "[0, 10]",
        ),
        case(
            "look_at_in_world = [0.0, -0.1, 0.45]",
            "look_at_in_world = [0.0, -1.25, 1.15]",
            "cameras.static.look_at_in_world",
            "where the camera stands",
        ),
        case("width = 200", "width = 100000", "cameras.static.width", "1..=4096"),
        case("width = 84", "width = 100000", "cameras.wrist.width", "1..=4096"),
        case("width = 84", "width = 0", "cameras.wrist.width", "1..=4096"),
        case(
            "fov_deg = 60.0",
            "fov_deg = 0.0",
            "cameras.static.fov_deg",
            "field of view",
        ),
        case(
            "front_center_in_world = [0.1, -0.22, 0.32]",
            "front_center_in_world = [3.0, -0.22, 0.32]",
            "drawer.front_center_in_world",
            "off the desk",
        ),
        case(
            "base_pos_in_world = [-0.34, -0.46, 0.24]",
            "base_pos_in_world = [-2.5, -0.46, 0.24]",
            "robot.base_pos_in_world",
            "reaches",
        ),
        case("ambient = 0.35", "ambient = -0.35", "lighting.ambient", "[0, 1]"),
        case(
            "surface = { color = [0.36, 0.22, 0.12], texture = \"dark-wood\" }",
            "surface = { color = [2.5, 0.22, 0.12], texture = \"dark-wood\" }",
            "desk.surface.color",
            "[0, 1]",
        ),
        case(
            "texture = \"marble\"",
            "texture = \"velvet\"",
            "door.cabinet_surface.texture",
            "velvet",
        ),
        case("friction_n = 4.0", "friction_n = -4.0", "drawer.friction_n", "positive"),
        case(
            "switch_depth_m = 0.01",
            "switch_depth_m = 0.05",
            "button.switch_depth_m",
            "less than travel_m",
        ),
        case(
            "lights = [{ direction = [0.3, 0.5, -1.0], intensity = 0.8 }]",
            "lights = [\n  { direction = [0.3, 0.5, -1.0], intensity = \"x\" },\n]",
            "lighting.lights",
            "invalid type",
        ),
        case(
            "lights = [{ direction = [0.3, 0.5, -1.0], intensity = 0.8 }]",
            "lights = [{ direction = [0.0, 0.0, 0.0], intensity = 0.8 }]",
            "lighting.lights[0].direction",
            "zero",
        ),
        case("far_m = 5.0", "far_m = -5.0", "cameras.static.far_m", "positive"),
        case("[desk]", "[desk]\nheight = 1.0", "desk.height", "unknown field"),
    ];
    let path = dir.path().join("L.toml");
    run_cases(&base, &path, &cases, &|p| Layout::load(p).map(drop).map_err(sim_parts));
}

/// A valid dataset of `n` demos with 6x8 wrist images in a fresh folder.
fn dataset(n: usize) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(n, 6, 8, 9);
    let mut w = DatasetWriter::open_or_create(dir.path(), info).unwrap();
    for d in &demos {
        w.append(d).unwrap();
    }
    dir
}

#[test]
fn manifests() {
    let d = dataset(2);
    let path = d.path().join(MANIFEST_FILE);
    let base = std::fs::read_to_string(&path).unwrap();
    let cases = [
        case(
            "control_hz = 30.0",
            "control_hz = \"fast\"",
            "control_hz",
            "invalid type",
        ),
        case(
            "    \"demo_0001.npz\",",
            "    \"demo_0001.npz\",\n    \"demo_0000.npz\",",
            "demos",
            "listed twice",
        ),
        case(
            "    \"demo_0001.npz\",",
            "    \"../demo_0001.npz\",",
            "demos",
            "not a file name",
        ),
        case("    \"demo_0001.npz\",", "    -5,", "demos", "invalid type"),
        case("version = 1", "version = 99", "version", "99"),
        case("format = \"kisgmm-demos\"", "format = \"npz\"", "format", "npz"),
    ];
    run_cases(&base, &path, &cases, &|p| {
        DemoDataset::load(p.parent().unwrap()).map(drop).map_err(core_parts)
    });
}

#[test]
fn skill_files() {
    let d = dataset(3);
    let ds = DemoDataset::load(d.path()).unwrap();
    let (skill, _) = fitted_skill(&ds);
    let path = d.path().join("skill.json");
    skill.save(&path).unwrap();
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let edits: Vec<(&str, Box<dyn Fn(&mut serde_json::Value)>, &str)> = vec![
        (
            "gmm",
            Box::new(|v| v["gmm"]["covariances"].as_array_mut().unwrap().truncate(10)),
            "covariance values",
        ),
        (
            "gmm",
            Box::new(|v| v["gmm"]["dim"] = serde_json::json!(1u64 << 40)),
            "limit",
        ),
        (
            "gmm",
            Box::new(|v| v["gmm"]["weights"][0] = serde_json::json!(-3.0)),
            "weights",
        ),
        (
            "gmm",
            Box::new(|v| v["gmm"]["means"][0] = serde_json::json!("x")),
            "invalid type",
        ),
        (
            "dt_secs",
            Box::new(|v| v["dt_secs"] = serde_json::json!("fast")),
            "invalid type",
        ),
        (
            "ref_point_in_world",
            Box::new(|v| v["ref_point_in_world"] = serde_json::json!([1.0, 2.0])),
            "length",
        ),
        (
            "stats",
            Box::new(|v| v.as_object_mut().unwrap().remove("stats").map(drop).unwrap_or(())),
            "missing",
        ),
        (
            "version",
            Box::new(|v| v["version"] = serde_json::json!(99)),
            "not supported",
        ),
    ];
    let mut failures = Vec::new();
    for (key, edit, needle) in &edits {
        let mut v = json.clone();
        edit(&mut v);
        std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
        match Skill::load(&path).map_err(core_parts) {
            Ok(_) => failures.push(format!("{key}: accepted")),
            Err((p, k, problem)) if p == path && k == *key && problem.contains(needle) => {}
            Err((p, k, problem)) => failures.push(format!("{key}: got {}: `{k}`: {problem}", p.display())),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Rewrites demo_0000.npz of `dir` with `edit` applied to its arrays.
fn edit_demo(dir: &Path, edit: impl FnOnce(&mut Vec<(String, NpyArray)>)) {
    let path = dir.join("demo_0000.npz");
    let mut arrays = read_npz_file(&path).unwrap();
    edit(&mut arrays);
    let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(n, a)| (n.as_str(), a)).collect();
    write_npz_file(&path, &refs).unwrap();
}

fn load_error(dir: &Path) -> (PathBuf, String, String) {
    core_parts(DemoDataset::load(dir).expect_err("a bad demo must be refused"))
}

/// An rgb array of the wrong image size is blamed on rgb (the manifest's camera says what
/// it should be), not on the depth that then disagrees with it.
#[test]
fn a_wrong_rgb_shape_is_blamed_on_rgb() {
    let d = dataset(1);
    edit_demo(d.path(), |arrays| {
        let rgb = &mut arrays.iter_mut().find(|(n, _)| n == "rgb").unwrap().1;
        let n = rgb.shape[0];
        rgb.shape = vec![n, 3, 16, 3];
    });
    let (p, key, problem) = load_error(d.path());
    assert!(p.ends_with("demo_0000.npz"));
    assert_eq!(key, "rgb", "{problem}");
    assert!(
        problem.contains("expected [") && problem.contains(", 6, 8, 3]"),
        "{problem}"
    );
}

#[test]
fn a_flipped_bit_in_a_demo_fails_its_checksum() {
    let d = dataset(1);
    let path = d.path().join("demo_0000.npz");
    let mut bytes = std::fs::read(&path).unwrap();
    // A byte well inside the first member's data (past its zip and npy headers).
    bytes[30 + 20 + 128 + 5] ^= 0x10;
    std::fs::write(&path, &bytes).unwrap();
    let (p, _, problem) = load_error(d.path());
    assert_eq!(p, path);
    assert!(problem.to_lowercase().contains("checksum"), "{problem}");
}

/// A deflated archive member of `data` under `name`.
fn deflated_zip(name: &str, data: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut cursor = std::io::Cursor::new(Vec::new());
    {
        let mut zip = zip::ZipWriter::new(&mut cursor);
        let opts = zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Deflated);
        zip.start_file(name, opts).unwrap();
        zip.write_all(data).unwrap();
        zip.finish().unwrap();
    }
    cursor.into_inner()
}

/// An npy header for `shape` of float64.
fn npy_header(shape: &str) -> Vec<u8> {
    let header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&(header.len() as u16).to_le_bytes());
    npy.extend_from_slice(header.as_bytes());
    npy
}

/// A demo whose t_secs header declares 70 million samples is refused from its header, and
/// a 1.7 GB array of zeros deflated into a small archive (the zip bomb of the issue) is
/// refused before it is inflated: the process's peak memory stays far below its size.
#[test]
fn archives_are_checked_against_their_declared_shapes_before_inflating() {
    let d = dataset(1);
    let path = d.path().join("demo_0000.npz");
    std::fs::write(&path, deflated_zip("t_secs.npy", &npy_header("(70000000,)"))).unwrap();
    let (p, key, problem) = load_error(d.path());
    assert_eq!((p, key.as_str()), (path.clone(), "t_secs"));
    assert!(problem.contains("limit"), "{problem}");

    // A valid t_secs of 6 samples, then positions declaring 70 million rows of zeros,
    // streamed into the archive a megabyte at a time (the test never holds them).
    let archive = {
        use std::io::Write;
        let mut cursor = std::io::Cursor::new(Vec::new());
        {
            let mut zip = zip::ZipWriter::new(&mut cursor);
            let opts = zip::write::FileOptions::default()
                .compression_method(zip::CompressionMethod::Deflated)
                .large_file(true);
            let t = NpyArray::new(vec![6], NpyData::F64((0..6).map(|i| i as f64 / 30.0).collect()));
            let mut t_bytes = Vec::new();
            kisgmm_core::write_npy(&mut t_bytes, &t).unwrap();
            zip.start_file("t_secs.npy", opts).unwrap();
            zip.write_all(&t_bytes).unwrap();
            zip.start_file("ee_pos_in_world.npy", opts).unwrap();
            zip.write_all(&npy_header("(70000000, 3)")).unwrap();
            let zeros = vec![0u8; 1 << 20];
            for _ in 0..(70_000_000 * 24) >> 20 {
                zip.write_all(&zeros).unwrap();
            }
            zip.finish().unwrap();
        }
        cursor.into_inner()
    };
    assert!(archive.len() < 4 << 20, "the bomb is small: {} bytes", archive.len());
    std::fs::write(&path, &archive).unwrap();
    let before = peak_resident_kb();
    let (_, key, problem) = load_error(d.path());
    assert_eq!(key, "ee_pos_in_world");
    assert!(problem.contains("shape is [70000000, 3], expected [6, 3]"), "{problem}");
    if let (Some(before), Some(after)) = (before, peak_resident_kb()) {
        // Inflating the member would take 1.6 GB; loading it must not add anything like it.
        assert!(
            after < before + (256 << 10),
            "peak resident memory rose from {before} to {after} kB"
        );
    }
}

/// The process's peak resident memory (kB), where /proc has it.
fn peak_resident_kb() -> Option<u64> {
    std::fs::read_to_string("/proc/self/status")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// A two-component skill fitted to a dataset's demos.
fn fitted_skill(ds: &DemoDataset) -> (Skill, kisgmm_core::GmmFit) {
    let cfg = kisgmm_core::SkillFitConfig {
        components: kisgmm_core::Components::Fixed(2),
        ..Default::default()
    };
    Skill::fit("drawer", &ds.demos, ds.info.control_hz, &cfg).unwrap()
}

// ---- property tests: random bytes, truncations and field values ----

/// Values a random field edit tries: wrong types, out of range, huge, non-finite.
const HOSTILE: &[&str] = &[
    "0",
    "-1",
    "1e12",
    "1000000000000",
    "4000000000000000000",
    "-0.5",
    "nan",
    "inf",
    "-inf",
    "\"x\"",
    "[]",
    "true",
    "{}",
    "[1, 2]",
    "2.5",
];

/// A key as an error names it: dotted identifiers with optional [i] indices.
fn is_clean_key(k: &str) -> bool {
    !k.is_empty()
        && k.split('.').all(|part| {
            let name = part.split('[').next().unwrap_or("");
            !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

/// Every assignment line of `base` set to every hostile value: `load` must return Ok or an
/// error naming `path` and a clean key. Returns how many edits were tried.
fn every_field_hostile(
    base: &str,
    path: &Path,
    load: &dyn Fn(&Path) -> Result<(), (PathBuf, String, String)>,
) -> usize {
    let lines: Vec<&str> = base.lines().collect();
    let mut tried = 0;
    let mut failures = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let Some((key, _)) = line.split_once(" = ") else {
            continue;
        };
        if key.trim_start().starts_with('#') || key.contains(['[', '{']) {
            continue;
        }
        for v in HOSTILE {
            let mut edited = lines.clone();
            let new = format!("{key} = {v}");
            edited[i] = &new;
            std::fs::write(path, edited.join("\n")).unwrap();
            tried += 1;
            if let Err((p, k, problem)) = load(path) {
                if p != path || !is_clean_key(&k) {
                    failures.push(format!("`{new}`: {}: `{k}`: {problem}", p.display()));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {tried} edits:\n{}",
        failures.len(),
        failures.join("\n")
    );
    tried
}

#[test]
fn every_job_config_field_with_hostile_values_loads_or_names_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("job.toml");
    let drawer = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/drawer.toml")).unwrap();
    let n = every_field_hostile(&drawer, &path, &|p| JobConfig::load(p).map(drop).map_err(core_parts));
    assert!(n > 300, "{n} edits");
}

#[test]
fn every_layout_field_with_hostile_values_loads_or_names_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("L.toml");
    let base = std::fs::read_to_string(kisgmm_sims::layouts_dir().join("A.toml")).unwrap();
    let n = every_field_hostile(&base, &path, &|p| Layout::load(p).map(drop).map_err(sim_parts));
    assert!(n > 600, "{n} edits");
}

#[test]
fn every_experiment_field_with_hostile_values_loads_or_names_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("e.toml");
    std::fs::create_dir_all(dir.path().join("configs")).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for skill in ["drawer", "button", "door"] {
        std::fs::copy(
            root.join(format!("configs/{skill}.toml")),
            dir.path().join(format!("configs/{skill}.toml")),
        )
        .unwrap();
    }
    let base = std::fs::read_to_string(root.join("experiments/table1.toml"))
        .unwrap()
        .replace("source_configs = \"../configs\"", "source_configs = \"configs\"");
    let n = every_field_hostile(&base, &path, &|p| {
        ExperimentConfig::load(p).map(drop).map_err(core_parts)
    });
    assert!(n > 50, "{n} edits");
}

/// Random truncations and random byte flips of a demo file: loading gives a demo or an
/// error naming the demo file, never a panic.
#[test]
fn random_damage_to_a_demo_file_is_an_error_naming_it() {
    let d = dataset(1);
    let path = d.path().join("demo_0000.npz");
    let good = std::fs::read(&path).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let mut refused = 0;
    for round in 0..300 {
        let mut bytes = good.clone();
        if round % 3 == 0 {
            bytes.truncate(rng.gen_range(0..good.len()));
        } else {
            for _ in 0..rng.gen_range(1..8) {
                let i = rng.gen_range(0..bytes.len());
                bytes[i] = rng.r#gen();
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        match DemoDataset::load(d.path()) {
            Ok(_) => {}
            Err(Error::Invalid { path: p, field, .. }) => {
                assert_eq!(p, path);
                assert!(!field.is_empty());
                refused += 1;
            }
            Err(other) => panic!("round {round}: {other}"),
        }
    }
    // A flipped byte anywhere is caught (a header, the zip structure or a CRC): only flips
    // that land on bytes nobody reads (a zip comment, padding) can load.
    assert!(refused >= 290, "{refused} of 300 damaged files refused");
}

/// Random truncations of a skill file, and random numbers in it: a skill or an error naming
/// the file, never a panic.
#[test]
fn random_damage_to_a_skill_file_is_an_error_naming_it() {
    let d = dataset(3);
    let ds = DemoDataset::load(d.path()).unwrap();
    let (skill, _) = fitted_skill(&ds);
    let path = d.path().join("skill.json");
    skill.save(&path).unwrap();
    let good = std::fs::read_to_string(&path).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let numbers: Vec<(usize, usize)> = {
        let b = good.as_bytes();
        let mut spans = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i] == b'-' || b[i].is_ascii_digit() {
                let start = i;
                while i < b.len() && (b[i].is_ascii_digit() || b".-eE+".contains(&b[i])) {
                    i += 1;
                }
                spans.push((start, i));
            }
            i += 1;
        }
        spans
    };
    for round in 0..300 {
        let text = if round % 2 == 0 {
            good[..rng.gen_range(0..good.len())].to_string()
        } else {
            let (a, b) = numbers[rng.gen_range(0..numbers.len())];
            let v = HOSTILE[rng.gen_range(0..HOSTILE.len())];
            format!("{}{v}{}", &good[..a], &good[b..])
        };
        std::fs::write(&path, &text).unwrap();
        if let Err(e) = Skill::load(&path) {
            let (p, key, _) = core_parts(e);
            assert_eq!(p, path);
            assert!(is_clean_key(&key), "round {round}: key `{key}`");
        }
    }
}

#[test]
fn demo_data_edits_stay_refused() {
    // A NaN in the demo's positions (the arrays' values, not only their shapes).
    let d = dataset(1);
    edit_demo(d.path(), |arrays| {
        let a = &mut arrays.iter_mut().find(|(n, _)| n == "ee_pos_in_world").unwrap().1;
        if let NpyData::F64(v) = &mut a.data {
            v[0] = f64::NAN;
        }
    });
    let (_, key, _) = load_error(d.path());
    assert_eq!(key, "ee_pos_in_world");
}

/// Random damage to a checkpoint's state or tensors: an error naming the damaged file (the
/// state's fields, the tensors' recorded size and hash), never a panic.
#[test]
fn random_damage_to_a_checkpoint_is_an_error_naming_the_file() {
    use kisgmm_core::tch::Tensor;
    let dir = tempfile::tempdir().unwrap();
    let tensors = vec![("w".to_string(), Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]))];
    let state = serde_json::json!({ "episode": 7, "curve": [0.5, 0.75] });
    let parts = tensors
        .iter()
        .map(|(k, t)| (k.clone(), kisgmm_core::CheckpointTensor::from(t)));
    let ck = kisgmm_core::write_checkpoint(dir.path(), "ep-000007", parts, &state).unwrap();
    let files: Vec<PathBuf> = ["state.json", "tensors.safetensors"]
        .iter()
        .map(|f| ck.join(f))
        .collect();
    let good: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).unwrap()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    let mut refused = 0;
    for round in 0..200 {
        let which = round % 2;
        let mut bytes = good[which].clone();
        if round % 3 == 0 {
            bytes.truncate(rng.gen_range(0..bytes.len()));
        } else {
            let i = rng.gen_range(0..bytes.len());
            bytes[i] ^= 1 << rng.gen_range(0..8);
        }
        std::fs::write(&files[which], &bytes).unwrap();
        match kisgmm_core::read_checkpoint::<serde_json::Value>(&ck) {
            Ok(_) => {}
            Err(Error::Invalid { path, field, problem }) => {
                // Damage to the size or hash state.json records shows as a mismatch of the
                // tensors, reported on them and naming state.json.
                let mismatch = which == 0 && path == files[1] && problem.contains("state.json recorded");
                assert!(path == files[which] || mismatch, "round {round}: {path:?}: {problem}");
                assert!(is_clean_key(&field), "round {round}: `{field}`");
                refused += 1;
            }
            Err(other) => panic!("round {round}: {other}"),
        }
        std::fs::write(&files[which], &good[which]).unwrap();
    }
    // Every change to the tensors is caught by the recorded size and hash; a flipped bit in
    // the state's JSON can still be valid JSON (a digit for another).
    assert!(refused >= 150, "{refused} of 200 refused");
}
