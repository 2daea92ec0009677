//! Chaos: `kisgmm run --quick` killed with SIGKILL at random moments, at least ten times,
//! then resumed to the end, writes the same table byte for byte as a run never interrupted.
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const KILLS: usize = 12;

fn run(exp: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_kisgmm"));
    c.arg("run")
        .arg(exp)
        .arg("--quick")
        .arg("--out")
        .arg(out)
        .args(["--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    c
}

#[test]
fn a_quick_run_killed_at_random_moments_resumes_to_the_same_table() {
    let dir = std::env::temp_dir().join(format!("kisgmm-chaos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let exp = kisgmm_tests::tiny_experiment(&dir);
    // The quick profile as small as the tiny experiment: every stage runs in well under a
    // second, so a kill can land in any of them (demos, fits, training, refinement, cells).
    let mut text = std::fs::read_to_string(&exp).unwrap();
    text.push_str(
        "\n[quick]\ntrials = 10\ndemos = 3\nsource_episodes = 4\nencoder_episodes = 1\nencoder_train_steps = 3\neval_every = 2\neval_trials = 2\ntarget_episodes = 3\n",
    );
    std::fs::write(&exp, text).unwrap();
    let (whole, chaos) = (dir.join("whole"), dir.join("chaos"));
    let t = Instant::now();
    assert!(run(&exp, &whole).status().unwrap().success());
    let uninterrupted = t.elapsed();

    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let mut kills = 0;
    let mut lives = 0;
    while kills < KILLS {
        lives += 1;
        let mut child = run(&exp, &chaos).spawn().unwrap();
        // Each life is shorter than the whole run (about 7 s here), longer than any one
        // stage, and starts libtorch and the plan again (about 0.5 s).
        std::thread::sleep(Duration::from_secs_f64(rng.gen_range(0.3..1.5)));
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "a resumed run failed: {status}");
            break;
        }
        child.kill().unwrap();
        child.wait().unwrap();
        kills += 1;
    }
    assert!(kills >= 10, "the run finished after {kills} kills in {lives} lives");
    assert!(!chaos.join("table.md").exists(), "the kills left the run unfinished");
    assert!(run(&exp, &chaos).status().unwrap().success(), "the last resume failed");
    for f in ["table.md", "table.csv"] {
        let a = std::fs::read(whole.join(f)).unwrap();
        let b = std::fs::read(chaos.join(f)).unwrap();
        assert!(
            a == b,
            "{f} differs after {kills} kills:\n{}\n---\n{}",
            String::from_utf8_lossy(&a),
            String::from_utf8_lossy(&b)
        );
    }
    eprintln!(
        "{kills} kills over {lives} lives; the uninterrupted run took {:.1} s",
        uninterrupted.as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
