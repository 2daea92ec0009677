//! Cross-crate integration tests for kisgmm.
//!
//! Shared fixtures for the tests in `tests/tests/`.
use std::path::{Path, PathBuf};
use std::process::Command;

use kisgmm_core::{CameraIntrinsics, DatasetInfo, Demo, LinearDemoConfig, WristFrames, linear_system_demos};

/// Synthetic demos with synthetic wrist RGB-D frames and camera poses, `h` x `w` pixels.
pub fn demos_with_images(count: usize, h: usize, w: usize, seed: u64) -> (DatasetInfo, Vec<Demo>) {
    let cfg = LinearDemoConfig {
        count,
        steps: 20,
        seed,
        ..LinearDemoConfig::default()
    };
    let mut info = cfg.dataset_info();
    info.camera = Some(CameraIntrinsics::from_fov(w as u32, h as u32, 75.0));
    let demos = linear_system_demos(&cfg)
        .into_iter()
        .enumerate()
        .map(|(i, mut d)| {
            let n = d.len();
            let rgb = (0..n * h * w * 3).map(|k| ((k * 7 + i * 13) % 256) as u8).collect();
            let depth_m = (0..n * h * w).map(|k| 0.2 + (k % 97) as f32 * 0.01).collect();
            let world_from_camera = d
                .ee_pos_in_world
                .iter()
                .map(|p| {
                    // Looking straight down: camera z = world -z, x = world x, y = world -y.
                    [
                        1.0, 0.0, 0.0, p[0], 0.0, -1.0, 0.0, p[1], 0.0, 0.0, -1.0, p[2], 0.0, 0.0, 0.0, 1.0,
                    ]
                })
                .collect();
            d.wrist = Some(WristFrames {
                height: h,
                width: w,
                rgb,
                depth_m,
                world_from_camera,
            });
            d.n_joints = 7;
            d.joint_pos_rad = (0..n * 7).map(|k| (k as f64 * 0.01).sin()).collect();
            d
        })
        .collect();
    (info, demos)
}

/// A Python interpreter that can import numpy, with the PYTHONPATH it needs. `./dev test`
/// installs numpy into the kisgmm cache and points KISGMM_PYTHONPATH at it.
pub fn python_with_numpy() -> (PathBuf, Option<String>) {
    let python = PathBuf::from(std::env::var("PYTHON").unwrap_or_else(|_| "python3".into()));
    let cache = std::env::var("KISGMM_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/kisgmm"));
    let candidates = [
        std::env::var("KISGMM_PYTHONPATH").ok(),
        Some(cache.join("py-tools").display().to_string()),
        None,
    ];
    for path in candidates {
        let mut cmd = Command::new(&python);
        cmd.args(["-c", "import numpy"]);
        if let Some(p) = &path {
            cmd.env("PYTHONPATH", p);
        }
        if cmd.output().is_ok_and(|o| o.status.success()) {
            return (python, path);
        }
    }
    panic!("no python3 with numpy found: run the tests with ./dev test, which installs it");
}

/// A small but complete KIS-GMM source job for the button.
pub fn job_config_text() -> &'static str {
    r#"
scene = "A"
skill = "button"

[demos]
count = 3
seed = 0
components = "2"

[train]
method = "kis-gmm"
episodes = 4
eval_every = 2
eval_trials = 2
checkpoint_every = 2
encoder_episodes = 1

[train.encoder]
train_steps = 3
batch_size = 4

[train.key]
batch_size = 4
frame_capacity = 10
steps_per_episode = 1

[train.key.detector]
channels = [8, 8]

[train.sacgmm]
warmup_decisions = 4

[train.sacgmm.sac]
hidden = [16]
batch_size = 4
"#
}

/// A tiny experiment over that job: every model of the paper in A and B, and the curves in
/// B, with two target episodes; written into `dir` with its config.
pub fn tiny_experiment(dir: &Path) -> PathBuf {
    button_experiment(
        dir,
        "tiny",
        r#"
scenes = ["A", "B"]
models = ["gmm", "sac-gmm-gt", "sac-gmm", "key-gmm", "kis-gmm-zero-shot", "kis-gmm-refined", "scratch"]
curves = ["B"]

[target]
episodes = 2
eval_every = 1
eval_trials = 2
checkpoint_every = 1
"#,
    )
}

/// An experiment of the button skill in `dir` named `name` (`dir/<name>.toml`): seed 0, 3
/// trials a cell, source scene A, its source job `job_config_text` in `dir/configs`, and
/// `rest` (the scenes, models and the rest of the file).
pub fn button_experiment(dir: &Path, name: &str, rest: &str) -> PathBuf {
    let configs = dir.join("configs");
    std::fs::create_dir_all(&configs).unwrap();
    std::fs::write(configs.join("button.toml"), job_config_text()).unwrap();
    let p = dir.join(format!("{name}.toml"));
    let head = format!(
        "name = \"{name}\"\nskills = [\"button\"]\nseeds = [0]\ntrials = 3\nsource_scene = \"A\"\nsource_configs = \"configs\"\n"
    );
    std::fs::write(&p, head + rest).unwrap();
    p
}

/// A simulated Franka (franka-sim's FCI server over MuJoCo) on a free loopback port, started
/// for a test and killed when dropped. `./dev test` installs franka-sim into the kisgmm
/// cache and points KISGMM_FRANKA_SIM at it.
pub struct FrankaSim {
    child: Option<std::process::Child>,
    pub port: u16,
    pub log: PathBuf,
    _dir: tempfile::TempDir,
}

impl FrankaSim {
    /// The arm only, its limits not enforced (franka-sim's defaults).
    pub fn start() -> FrankaSim {
        FrankaSim::start_with(false, &[])
    }

    /// With the Franka Hand's server too (`gripper`: on the protocol's fixed port 1338, so
    /// one such server at a time on a machine), and franka-sim's options `extra` (such as
    /// `--enforce-motion-limits`, which makes a broken limit a reflex as on the robot).
    pub fn start_with(gripper: bool, extra: &[&str]) -> FrankaSim {
        FrankaSim::launch(gripper, extra, None)
    }

    /// The arm only, through `tests/franka/push_server.py`: while `push_file` holds a number,
    /// the robot reports that external force (N) on the hand along z (franka-sim itself
    /// always reports none).
    pub fn start_pushed(push_file: &Path) -> FrankaSim {
        FrankaSim::launch(false, &[], Some(push_file))
    }

    fn launch(gripper: bool, extra: &[&str], push_file: Option<&Path>) -> FrankaSim {
        let cache = std::env::var("KISGMM_CACHE")
            .map(PathBuf::from)
            .unwrap_or_else(|_| PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/kisgmm"));
        let root = std::env::var("KISGMM_FRANKA_SIM")
            .map(PathBuf::from)
            .unwrap_or_else(|_| cache.join("franka-sim-1.1.7"));
        let server = root.join("bin/run-franka-sim-server");
        let mjcf = root.join("mjcf/fr3.xml");
        assert!(
            server.exists() && mjcf.exists(),
            "franka-sim is not installed at {}: run the tests with ./dev test, which installs it",
            root.display()
        );
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("franka-sim.log");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let out = std::fs::File::create(&log).unwrap();
        let mut args: Vec<String> = ["--physics", "mujoco", "--port", &port.to_string()]
            .iter()
            .map(|a| a.to_string())
            .collect();
        if !gripper {
            args.push("--no-gripper".into());
        }
        args.extend(extra.iter().map(|a| a.to_string()));
        let mut command = match push_file {
            None => Command::new(&server),
            Some(f) => {
                let mut c = Command::new(root.join("bin/python"));
                c.arg(concat!(env!("CARGO_MANIFEST_DIR"), "/franka/push_server.py"))
                    .env("KISGMM_PUSH_FILE", f);
                c
            }
        };
        let child = command
            .args(&args)
            .env("FR3_MJCF", &mjcf)
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        let sim = FrankaSim {
            child: Some(child),
            port,
            log,
            _dir: dir,
        };
        // Ready once it listens (its log says so after the bind).
        let t = std::time::Instant::now();
        while t.elapsed() < std::time::Duration::from_secs(60) {
            if std::fs::read_to_string(&sim.log).is_ok_and(|l| l.contains("listening")) {
                return sim;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        panic!(
            "franka-sim never listened: {}",
            std::fs::read_to_string(&sim.log).unwrap_or_default()
        );
    }

    pub fn address(&self) -> String {
        format!("127.0.0.1:{}", self.port)
    }

    /// The server's process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, std::process::Child::id)
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // Best effort at the end of a test: the process may have ended on its own.
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A test's scratch folder under the system's temporary folder, named after the test and the
/// process: emptied when made, removed when the guard drops after the test passed, kept after
/// a failure to look at. (Before, several tests left theirs behind: about 75 MB in /tmp per
/// `./dev test`.)
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(prefix: &str, name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("kisgmm-{prefix}-{name}-{}", std::process::id()));
        if d.exists() {
            std::fs::remove_dir_all(&d).unwrap_or_else(|e| panic!("emptying {}: {e}", d.display()));
        }
        std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("making {}: {e}", d.display()));
        Scratch(d)
    }
}

impl std::ops::Deref for Scratch {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() && self.0.exists() {
            if let Err(e) = std::fs::remove_dir_all(&self.0) {
                eprintln!("leaving {}: {e}", self.0.display());
            }
        }
    }
}
