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
    let whole = dir.join("whole");
    let t = Instant::now();
    assert!(run(&exp, &whole).status().unwrap().success());
    let uninterrupted = t.elapsed();
    let same_table = |chaos: &Path, kills: usize| {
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
    };

    // Lives of 0.3-1.5 s: each shorter than the whole run (about 6-7 s here), longer than
    // any one stage, and each starts libtorch and the plan again (about 0.5 s), so kills land
    // in every stage. On an idle machine a run can reach its end within the kills: it is
    // checked, and another run is killed from its start until there were enough kills.
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let (mut kills, mut lives, mut runs) = (0, 0, 0);
    while kills < KILLS {
        runs += 1;
        let chaos = dir.join(format!("chaos-{runs}"));
        let mut killed_here = 0;
        loop {
            lives += 1;
            let mut child = run(&exp, &chaos).spawn().unwrap();
            std::thread::sleep(Duration::from_secs_f64(rng.gen_range(0.3..1.5)));
            if let Some(status) = child.try_wait().unwrap() {
                assert!(status.success(), "a resumed run failed: {status}");
                break;
            }
            child.kill().unwrap();
            child.wait().unwrap();
            kills += 1;
            killed_here += 1;
            if kills >= KILLS {
                break;
            }
        }
        // Resumed to the end (a run that ended in its last life has nothing left to do).
        assert!(run(&exp, &chaos).status().unwrap().success(), "the last resume failed");
        assert!(
            killed_here > 0,
            "a run ended in its first life: the lives are longer than the whole run"
        );
        same_table(&chaos, killed_here);
    }
    eprintln!(
        "{kills} kills over {lives} lives in {runs} runs; the uninterrupted run took {:.1} s",
        uninterrupted.as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
