//! The session layer alone drives whole jobs: events arrive in order with stable stage ids,
//! a cancelled job leaves its run resumable, and the resumed run ends as an uninterrupted one;
//! a paused job waits and goes on to the same run.
use std::path::Path;
use std::time::Duration;

use kisgmm_core::{JobConfig, ProtocolEvent, StageId, TrainEvent};
use kisgmm_session::{
    ExperimentSpec, JobEvent, JobHandle, JobOutcome, JobSpec, JobStatus, Session, StageStatus, TrainSpec, Unit,
};
use kisgmm_tests::{job_config_text, tiny_experiment};

fn scratch(name: &str) -> kisgmm_tests::Scratch {
    kisgmm_tests::Scratch::new("session", name)
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Every event of `job` until its end; `on_event` may cancel it.
fn drain(job: &mut JobHandle, mut on_event: impl FnMut(&JobEvent, &JobHandle)) -> Vec<JobEvent> {
    let mut events = Vec::new();
    while !job.is_over() {
        if let Some(e) = job.next_event(Duration::from_secs(60)) {
            on_event(&e, job);
            events.push(e);
        }
    }
    events
}

fn experiment(file: &Path, out: &Path) -> JobSpec {
    JobSpec::Experiment(ExperimentSpec {
        file: file.to_path_buf(),
        quick: false,
        out: Some(out.to_path_buf()),
        work: None,
        workers: 1,
        max_stages: None,
        rerun: None,
        rerun_trials: 0,
    })
}

/// Checks that the stage events of one run come in order: each stage starts before its
/// inner events and finishes after them, with the id the plan gave its index.
fn check_order(events: &[JobEvent], plan: &[StageId]) {
    let mut running: Option<usize> = None;
    for e in events {
        let JobEvent::Protocol(p) = e else { continue };
        let (index, id) = match p {
            ProtocolEvent::StageStarted { index, id } => {
                assert!(running.is_none(), "one worker runs one stage at a time");
                running = Some(*index);
                (*index, id)
            }
            ProtocolEvent::Train { index, id, .. }
            | ProtocolEvent::Prepare { index, id, .. }
            | ProtocolEvent::Trial { index, id, .. }
            | ProtocolEvent::Cell { index, id, .. } => {
                assert_eq!(running, Some(*index), "{p:?} outside its stage");
                (*index, id)
            }
            ProtocolEvent::StageFinished { index, id, .. } => {
                assert_eq!(running.take(), Some(*index));
                (*index, id)
            }
            ProtocolEvent::StageSkipped { index, id } => (*index, id),
            ProtocolEvent::Planned(_) | ProtocolEvent::Finished { .. } => continue,
        };
        assert_eq!(&plan[index], id, "stage {index}");
    }
}

#[test]
fn an_experiment_driven_through_the_session_cancels_and_resumes_to_the_uninterrupted_table() {
    let dir = scratch("experiment");
    let file = tiny_experiment(&dir);
    let mut session = Session::simulated();

    // Uninterrupted.
    let whole = dir.join("whole");
    let id = session.start(experiment(&file, &whole)).unwrap();
    assert_eq!(id, 1);
    let mut job = session
        .start_detached(experiment(&file, &dir.join("cancelled-at-once")))
        .unwrap();
    job.cancel();
    // A job cancelled before its first stage ends cancelled, having written no cell.
    let events = drain(&mut job, |_, _| {});
    assert_eq!(events.last(), Some(&JobEvent::Cancelled));
    assert!(matches!(job.wait(), Err(e) if e.is_cancelled()));
    let mut whole_events = Vec::new();
    while session.running() > 0 {
        std::thread::sleep(Duration::from_millis(50));
        whole_events.extend(session.poll().into_iter().map(|(_, e)| e));
    }
    whole_events.extend(session.poll().into_iter().map(|(_, e)| e));
    let plan: Vec<StageId> = match &whole_events[..] {
        [JobEvent::Protocol(ProtocolEvent::Planned(stages)), ..] => stages.iter().map(|s| s.id.clone()).collect(),
        other => panic!("the plan does not come first: {:?}", other.first()),
    };
    assert!(plan.iter().any(|id| id.as_str() == "button/seed-0/kis-gmm"), "{plan:?}");
    assert!(
        plan.iter()
            .any(|id| id.as_str() == "cells/button/seed-0/kis-gmm-refined/B-none"),
        "{plan:?}"
    );
    check_order(&whole_events, &plan);
    let view = session.job(1).unwrap().view();
    assert_eq!(view.status, JobStatus::Finished);
    assert_eq!(view.progress, Some((plan.len(), plan.len(), Unit::Stages)));
    assert!(view.stages.iter().all(|s| s.status == StageStatus::Done));
    assert_eq!(view.cells.len(), 7 * 2);
    let Some(JobOutcome::Experiment { table, .. }) = &view.outcome else {
        panic!("no outcome: {:?}", view.outcome);
    };
    assert_eq!(table, &read(&whole.join("table.md")));

    // Cancelled after the third stage finished, then started again.
    let half = dir.join("half");
    let mut job = session.start_detached(experiment(&file, &half)).unwrap();
    let mut finished = 0;
    let events = drain(&mut job, |e, job| {
        if let JobEvent::Protocol(ProtocolEvent::StageFinished { .. }) = e {
            finished += 1;
            if finished == 3 {
                job.cancel();
            }
        }
    });
    assert_eq!(events.last(), Some(&JobEvent::Cancelled));
    assert_eq!(job.view().status, JobStatus::Cancelled);
    let done_before = job
        .view()
        .stages
        .iter()
        .filter(|s| s.status == StageStatus::Done)
        .count();
    assert!((3..plan.len()).contains(&done_before), "{done_before} stages done");
    assert!(!half.join("table.md").exists());
    drop(job);
    let mut job = session.start_detached(experiment(&file, &half)).unwrap();
    let events = drain(&mut job, |_, _| {});
    let planned = match &events[0] {
        JobEvent::Protocol(ProtocolEvent::Planned(stages)) => stages.clone(),
        other => panic!("{other:?}"),
    };
    // The same ids, and the plan knows what the cancelled run finished.
    assert_eq!(planned.iter().map(|s| s.id.clone()).collect::<Vec<_>>(), plan);
    assert_eq!(planned.iter().filter(|s| s.done).count(), done_before);
    check_order(&events, &plan);
    let skipped = events
        .iter()
        .filter(|e| matches!(e, JobEvent::Protocol(ProtocolEvent::StageSkipped { .. })))
        .count();
    assert_eq!(skipped, done_before);
    job.wait().unwrap();
    for f in ["table.md", "table.csv"] {
        assert_eq!(read(&half.join(f)), read(&whole.join(f)), "{f}");
    }
    // The curves too, but for their wall times.
    let curves = |out: &Path| -> Vec<String> {
        read(&out.join("curves.csv"))
            .lines()
            .map(|l| {
                let mut f: Vec<&str> = l.split(',').collect();
                f.remove(6);
                f.join(",")
            })
            .collect()
    };
    assert_eq!(curves(&half), curves(&whole));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_training_job_cancelled_through_the_session_resumes_to_the_same_curve() {
    let dir = scratch("train");
    let config = dir.join("button.toml");
    // Long enough that a cancel sent at episode 2 reaches the job before its end.
    let text = job_config_text().replace("episodes = 4\neval_every = 2", "episodes = 30\neval_every = 10");
    std::fs::write(&config, text).unwrap();
    let cfg = JobConfig::load(&config).unwrap();
    let mut session = Session::simulated();
    let curve = |out: &Path| {
        kisgmm_core::RunDir::new(out)
            .read_curve()
            .unwrap()
            .iter()
            .map(|p| (p.episode, p.success_rate, p.train_success_rate))
            .collect::<Vec<_>>()
    };

    let whole = dir.join("whole");
    let mut job = session
        .start_detached(JobSpec::Train(TrainSpec::new_run(&config, whole.clone()).unwrap()))
        .unwrap();
    let events = drain(&mut job, |_, _| {});
    // Progress counts episodes up to the config's, the curve gains a point per evaluation.
    assert!(events.contains(&JobEvent::Progress {
        done: cfg.train.episodes,
        total: cfg.train.episodes,
        unit: Unit::Episodes
    }));
    let points = events
        .iter()
        .filter(|e| matches!(e, JobEvent::Train(TrainEvent::Evaluated(_))))
        .count();
    assert_eq!(points, 4, "episodes 0, 10, 20 and 30");
    assert_eq!(job.view().curve.len(), 4);
    let Ok(JobOutcome::Trained { episodes, .. }) = job.wait() else {
        panic!("the job did not train");
    };
    assert_eq!(episodes, cfg.train.episodes);

    // Cancelled from its second training episode on, then resumed by a second job.
    let split = dir.join("split");
    let spec = JobSpec::Train(TrainSpec::new_run(&config, split.clone()).unwrap());
    let mut job = session.start_detached(spec).unwrap();
    let events = drain(&mut job, |e, job| {
        if let JobEvent::Train(TrainEvent::Episode { episode: 2, .. }) = e {
            job.cancel();
        }
    });
    assert_eq!(events.last(), Some(&JobEvent::Cancelled));
    drop(job);
    let stopped_at = kisgmm_core::RunDir::new(&split).latest().unwrap().unwrap().episode;
    assert!((2..cfg.train.episodes).contains(&stopped_at), "stopped at {stopped_at}");
    // The folder holds a run now: a new run there is refused, a resumed one continues.
    assert!(TrainSpec::new_run(&config, split.clone()).is_err());
    let mut job = session
        .start_detached(JobSpec::Train(TrainSpec::resume(split.clone()).unwrap()))
        .unwrap();
    let events = drain(&mut job, |_, _| {});
    let first_episode = events.iter().find_map(|e| match e {
        JobEvent::Train(TrainEvent::Episode { episode, .. }) => Some(*episode),
        _ => None,
    });
    assert_eq!(
        first_episode,
        Some(stopped_at + 1),
        "the resumed job goes on where it stopped"
    );
    job.wait().unwrap();
    assert_eq!(curve(&split), curve(&whole));
    assert_eq!(
        read(&split.join("curve.csv")).lines().count(),
        read(&whole.join("curve.csv")).lines().count()
    );

    // Paused at its second episode: it trains no further episode until resumed, then ends
    // in the same run as the uninterrupted one (it kept its replay buffer and optimisers).
    let paused = dir.join("paused");
    let mut job = session
        .start_detached(JobSpec::Train(TrainSpec::new_run(&config, paused.clone()).unwrap()))
        .unwrap();
    while !job.is_paused() && !job.is_over() {
        if let Some(JobEvent::Train(TrainEvent::Episode { episode: 2, .. })) = job.next_event(Duration::from_secs(60)) {
            job.pause();
        }
    }
    let paused_at = std::time::Instant::now();
    assert_eq!(job.view().status, JobStatus::Paused);
    assert!(job.is_paused() && !job.is_over());
    // The episode under way when the pause came may still end; none after it: the job falls
    // quiet (a second without an episode, however long the last one took on a busy machine)
    // having trained at most one more.
    let mut last = 2;
    let (mut quiet_since, waiting) = (std::time::Instant::now(), std::time::Instant::now());
    while quiet_since.elapsed() < Duration::from_secs(1) && waiting.elapsed() < Duration::from_secs(30) {
        if let Some(JobEvent::Train(TrainEvent::Episode { episode, .. })) = job.next_event(Duration::from_millis(100)) {
            last = episode;
            quiet_since = std::time::Instant::now();
        }
    }
    assert!(
        quiet_since.elapsed() >= Duration::from_secs(1),
        "the paused job never fell quiet"
    );
    assert!(last <= 3, "a paused job trained on to episode {last}");
    assert_eq!(job.view().status, JobStatus::Paused);
    // Held six seconds more: the pause is seven seconds or more in all, none of it the run's
    // (long beside the run's own 2 s, so that a loaded machine's slowing of the run is not
    // taken for the pause: with a 3 s pause and a 1.5 s margin, a paused run once took 3.38 s
    // against 1.85 s uninterrupted, its pause left out but the run slowed by the tests beside it).
    std::thread::sleep(Duration::from_secs(6));
    job.poll();
    assert_eq!(job.view().status_label(), "paused", "the job waits");
    let pause_secs = paused_at.elapsed().as_secs_f64();
    job.resume();
    assert_eq!(job.view().status, JobStatus::Running);
    let events = drain(&mut job, |_, _| {});
    assert_eq!(
        events.iter().find_map(|e| match e {
            JobEvent::Train(TrainEvent::Episode { episode, .. }) => Some(*episode),
            _ => None,
        }),
        Some(last + 1),
        "the resumed job goes on with the episode after the pause"
    );
    job.wait().unwrap();
    assert_eq!(curve(&paused), curve(&whole));
    // Its wall time leaves the pause out: about the uninterrupted run's, not the pause more
    // (counted in, the pause alone would put it past this bound).
    let wall = |out: &Path| {
        kisgmm_core::RunDir::new(out)
            .read_curve()
            .unwrap()
            .last()
            .unwrap()
            .wall_secs
    };
    assert!(
        wall(&paused) < wall(&whole) + pause_secs / 2.0,
        "the paused run took {:.2} s of wall time, the uninterrupted one {:.2} s, the pause {pause_secs:.2} s",
        wall(&paused),
        wall(&whole)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_experiment_in_random_layouts_draws_them_once_and_summarises_over_them() {
    let dir = scratch("random-layouts");
    let file = kisgmm_tests::button_experiment(
        &dir,
        "random",
        r#"
scenes = ["A"]
models = ["gmm"]

[random_layouts]
seeds = [5]
count = 2

[quick]
random_layouts = 1
"#,
    );
    let out = dir.join("out");
    let mut session = Session::simulated();
    let run = |session: &mut Session| session.start_detached(experiment(&file, &out)).unwrap().wait().unwrap();
    let JobOutcome::Experiment { cells, table, .. } = run(&mut session) else {
        panic!("not an experiment outcome");
    };
    // A and both layouts, each a file beside the results that loads as a layout.
    let scenes: Vec<&str> = cells.iter().map(|c| c.scene.as_str()).collect();
    assert_eq!(scenes, ["A", "R5-00", "R5-01"]);
    let layout_files = ["R5-00", "R5-01"].map(|n| out.join("layouts").join(format!("{n}.toml")));
    for p in &layout_files {
        kisgmm_sims::Layout::load(p).unwrap();
    }
    // The summary over layouts: the mean, the spread and the worst of the two.
    assert!(table.contains("## Random layouts"), "{table}");
    let csv = read(&out.join("generalisation.csv"));
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    let rates: Vec<f64> = cells[1..].iter().map(|c| c.success_rate).collect();
    let mean = (rates[0] + rates[1]) / 2.0;
    assert_eq!(&row[..4], ["button", "gmm", "none", "2"], "{csv}");
    assert!((row[4].parse::<f64>().unwrap() - mean).abs() < 1e-4, "{csv}");
    let worst = rates[0].min(rates[1]);
    assert!((row[7].parse::<f64>().unwrap() - worst).abs() < 1e-4, "{csv}");
    // A second run draws nothing again and evaluates nothing again.
    let before: Vec<String> = layout_files.iter().map(|p| read(p)).collect();
    let mtimes: Vec<_> = layout_files
        .iter()
        .map(|p| std::fs::metadata(p).unwrap().modified().unwrap())
        .collect();
    let JobOutcome::Experiment { stages_skipped, .. } = run(&mut session) else {
        panic!("not an experiment outcome");
    };
    assert_eq!(stages_skipped, 4, "the skill and three cells");
    for ((p, text), mtime) in layout_files.iter().zip(&before).zip(&mtimes) {
        assert_eq!(&read(p), text);
        assert_eq!(&std::fs::metadata(p).unwrap().modified().unwrap(), mtime);
    }
}
