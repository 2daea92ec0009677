//! Recordings for the rerun viewer: a short simulated episode is written to an `.rrd` and
//! read back with rerun's own decoder, and what comes back is checked against the simulation.
use std::collections::{BTreeMap, BTreeSet};

use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{Env, ResetOptions, SkillKind};
use kisgmm_session::{RecordedEnv, Recording, RecordingKind, RerunSink, rerun_paths as paths};
use kisgmm_sims::{ScenePart, ScriptedExpert};
use rerun::log::Chunk;

mod rrd;
use rrd::{column, entities_holding, read_chunks};

fn translation_id() -> rerun::ComponentIdentifier {
    rerun::Transform3D::descriptor_translation().component
}

/// How many wrist camera images a recording holds.
fn wrist_images(chunks: &[Chunk]) -> usize {
    let rgb = rerun::Image::descriptor_buffer().component;
    chunks
        .iter()
        .filter(|c| c.entity_path().to_string() == format!("/{}", paths::WRIST_RGB))
        .map(|c| c.num_events_for_component(rgb).unwrap_or(0))
        .sum::<u64>() as usize
}

/// A drawer episode in scene A with the wrist camera on, recorded into `path`: the number of
/// steps taken, the moving parts at the end and the hand's positions (reset included).
fn record_episode(path: &std::path::Path, max_steps: usize) -> (usize, Vec<ScenePart>, Vec<[f64; 3]>, f64) {
    let rec = Recording::open(
        &RerunSink::Save(path.to_path_buf()),
        "test episode",
        RecordingKind::Episodes,
    )
    .unwrap();
    let env = kisgmm_sims::SimWorkbench::default()
        .sim_env("A", SkillKind::Drawer)
        .unwrap();
    let mut env = RecordedEnv::new(env, rec.clone(), 1);
    let opts = ResetOptions {
        render: true,
        ..ResetOptions::default()
    };
    let obs = env.reset(7, &opts).unwrap();
    let sim = env.inner();
    let mut expert = ScriptedExpert::new(SkillKind::Drawer, &sim.config().layout, sim.ground_truth_ref_point());
    let mut hand = vec![obs.ee_pos_in_world];
    let mut steps = 0;
    while steps < max_steps {
        let r = env.step(&expert.act(&Vector3::from(hand[steps]))).unwrap();
        steps += 1;
        hand.push(r.observation.ee_pos_in_world);
        if r.done {
            break;
        }
    }
    let parts = env.inner().scene_parts();
    let sim_time = env.inner().time_secs();
    drop(env);
    rec.finish().unwrap();
    (steps, parts, hand, sim_time)
}

#[test]
fn a_recorded_episode_reads_back_with_its_entities_frames_and_transforms() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs/episode.rrd");
    let (steps, parts, hand, sim_time) = record_episode(&path, 40);
    assert_eq!(steps, 40, "the expert should not finish the drawer in 40 steps");
    assert!(path.exists(), "finish gives the file its name");
    assert!(!dir.path().join("runs/episode.rrd.part").exists());

    let chunks = read_chunks(&path);
    let entities = entities_holding(
        &chunks,
        &[
            paths::WORLD,
            paths::HAND,
            paths::TRAJECTORY,
            paths::WRIST,
            paths::WRIST_RGB,
            paths::WRIST_DEPTH,
        ],
    );
    assert!(entities.contains(&format!("/{}/ground_truth", paths::REF_POINT)));
    for group in ["desk", "drawer", "robot"] {
        assert!(
            entities
                .iter()
                .any(|e| e.starts_with(&format!("/{}/{group}", paths::SCENE))),
            "no {group} part in {entities:?}"
        );
    }

    // One frame per step, the reset included, on each of the step, frame and sim_time
    // timelines; everything in episode 0.
    let pos = rerun::Points3D::descriptor_positions().component;
    let by_step = column::<3>(&chunks, paths::HAND, paths::STEP, pos);
    assert_eq!(by_step.len(), steps + 1);
    assert_eq!(
        by_step.iter().map(|(t, _)| *t).collect::<Vec<_>>(),
        (0..=steps as i64).collect::<Vec<_>>()
    );
    let by_frame = column::<3>(&chunks, paths::HAND, paths::FRAME, pos);
    assert_eq!(by_frame.len(), steps + 1);
    let by_episode = column::<3>(&chunks, paths::HAND, paths::EPISODE, pos);
    assert!(by_episode.iter().all(|(t, _)| *t == 0));
    let by_time = column::<3>(&chunks, paths::HAND, paths::SIM_TIME, pos);
    let last_ns = by_time.last().unwrap().0;
    assert!(
        (last_ns as f64 * 1e-9 - sim_time).abs() < 1e-6,
        "{last_ns} ns vs {sim_time} s"
    );
    for (i, (_, p)) in by_step.iter().enumerate() {
        for k in 0..3 {
            assert!((p[0][k] as f64 - hand[i][k]).abs() < 1e-5, "hand at step {i}");
        }
    }
    let images = wrist_images(&chunks);
    assert_eq!(images, steps + 1, "one wrist image per step");

    // The wrist camera rides on the hand: its pose at every step a few centimetres from it.
    let cams = column::<3>(&chunks, paths::WRIST, paths::STEP, translation_id());
    assert_eq!(cams.len(), steps + 1);
    for (i, (_, c)) in cams.iter().enumerate() {
        let d = (0..3)
            .map(|k| (c[0][k] as f64 - hand[i][k]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(d < 0.15, "step {i}: the camera {d:.3} m from the hand");
    }

    // Every moving part's latest logged transform is the simulation's at the last step (a
    // part at rest is not logged again); the arm's links move at every step.
    let translation = translation_id();
    let mut every_step = 0;
    for part in parts.iter().filter(|p| p.moving) {
        let logged = column::<3>(
            &chunks,
            &format!("{}/{}", paths::SCENE, part.name),
            paths::FRAME,
            translation,
        );
        assert!(
            !logged.is_empty() && logged[0].0 == 0,
            "{}: logged from the reset",
            part.name
        );
        let (_, last) = logged.last().unwrap();
        for k in 0..3 {
            assert!(
                (last[0][k] as f64 - part.pos_in_world[k]).abs() < 1e-5,
                "{}: logged {:?}, simulated {:?}",
                part.name,
                last[0],
                part.pos_in_world
            );
        }
        if part.name.starts_with("robot/") && logged.len() == steps + 1 {
            every_step += 1;
        }
    }
    assert!(parts.iter().any(|p| p.moving && p.name.starts_with("drawer/")));
    assert!(every_step >= 5, "{every_step} arm links logged at every step");

    // Static parts go in once, without a timeline.
    let statics: BTreeMap<String, usize> = chunks
        .iter()
        .filter(|c| c.is_static() && c.entity_path().to_string().starts_with("/world/scene/desk"))
        .fold(BTreeMap::new(), |mut m, c| {
            *m.entry(c.entity_path().to_string()).or_default() += 1;
            m
        });
    assert!(!statics.is_empty());
}

#[test]
fn a_recording_that_cannot_be_written_says_where() {
    let dir = tempfile::tempdir().unwrap();
    // A file where the folder should be.
    std::fs::write(dir.path().join("taken"), b"x").unwrap();
    let Err(e) = Recording::open(
        &RerunSink::Save(dir.path().join("taken/episode.rrd")),
        "x",
        RecordingKind::Episodes,
    ) else {
        panic!("opening under a file should fail");
    };
    assert!(e.to_string().contains("taken"), "{e}");
}

#[test]
fn connecting_where_no_viewer_listens_fails_at_once_and_names_the_address() {
    // A port that was free a moment ago.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("rerun+http://127.0.0.1:{port}/proxy");
    let t = std::time::Instant::now();
    let Err(e) = Recording::open(&RerunSink::Connect(addr.clone()), "x", RecordingKind::Episodes) else {
        panic!("nothing listens at {addr}");
    };
    assert!(t.elapsed() < std::time::Duration::from_secs(5));
    assert!(e.to_string().contains(&addr), "{e}");
    let words = ["connect".to_string(), "nonsense".to_string()];
    let Err(e) = Recording::open(&RerunSink::parse(&words).unwrap(), "x", RecordingKind::Episodes) else {
        panic!("not an address");
    };
    assert!(e.to_string().contains("nonsense"), "{e}");
}

#[test]
fn an_exported_dataset_reads_back_with_every_demo_its_frames_and_the_marked_point() {
    use kisgmm_core::{DatasetWriter, MarkedRefPoint};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("demos");
    let (info, demos) = kisgmm_tests::demos_with_images(3, 8, 10, 5);
    let mut w = DatasetWriter::open_or_create(&data, info).unwrap();
    for d in &demos {
        w.append(d).unwrap();
    }
    let marked = [0.41, 0.12, 0.63];
    w.set_marked_ref_point(Some(MarkedRefPoint {
        pos_in_world: marked,
        camera: "wrist".into(),
        pixel: [4.0, 5.0],
    }))
    .unwrap();
    let path = dir.path().join("demos.rrd");
    let n = kisgmm_session::export_dataset(&data, &RerunSink::Save(path.clone())).unwrap();
    assert_eq!(n, 3);

    let chunks = read_chunks(&path);
    let entities = entities_holding(
        &chunks,
        &[
            paths::HAND,
            paths::TRAJECTORY,
            paths::WRIST,
            paths::WRIST_RGB,
            paths::WRIST_DEPTH,
        ],
    );
    for kind in ["demos", "marked"] {
        assert!(
            entities.contains(&format!("/{}/{kind}", paths::REF_POINT)),
            "no {kind} reference point in {entities:?}"
        );
    }
    // Each demo is its own episode on the episode timeline, one hand point and one wrist image
    // per step, at the demo's own positions.
    let pos = rerun::Points3D::descriptor_positions().component;
    let by_episode = column::<3>(&chunks, paths::HAND, paths::EPISODE, pos);
    let total: usize = demos.iter().map(|d| d.len()).sum();
    assert_eq!(by_episode.len(), total);
    for (i, d) in demos.iter().enumerate() {
        let in_episode: Vec<_> = by_episode.iter().filter(|(t, _)| *t == i as i64).collect();
        assert_eq!(in_episode.len(), d.len(), "demo {i}");
    }
    let by_frame = column::<3>(&chunks, paths::HAND, paths::FRAME, pos);
    let flat: Vec<[f64; 3]> = demos.iter().flat_map(|d| d.ee_pos_in_world.iter().copied()).collect();
    for (k, (_, p)) in by_frame.iter().enumerate() {
        for a in 0..3 {
            assert!((p[0][a] as f64 - flat[k][a]).abs() < 1e-5, "frame {k}");
        }
    }
    let images = wrist_images(&chunks);
    assert_eq!(images, total, "one wrist image per step");
    // The marked point goes in before the first step, on no timeline of the demos'.
    let p = chunks
        .iter()
        .filter(|c| c.entity_path().to_string() == format!("/{}/marked", paths::REF_POINT))
        .flat_map(|c| c.iter_slices::<[f32; 3]>(pos).map(|s| s.to_vec()).collect::<Vec<_>>())
        .find_map(|v| v.first().copied())
        .expect("the marked point's position");
    for a in 0..3 {
        assert!((p[a] as f64 - marked[a]).abs() < 1e-6);
    }
}

#[test]
fn a_record_job_with_a_rerun_sink_saves_its_dataset_as_a_recording() {
    use kisgmm_session::{DemoSource, JobSpec, RecordSpec, Session};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("recordings/record.rrd");
    let spec = JobSpec::Record(RecordSpec {
        source: DemoSource::Synthetic(Default::default()),
        count: 2,
        out: dir.path().join("demos"),
        rerun: None,
    });
    assert!(spec.can_record());
    let spec = spec.recorded(kisgmm_session::RerunSpec {
        sink: RerunSink::Save(path.clone()),
        every: 1,
    });
    Session::simulated().start_detached(spec).unwrap().wait().unwrap();
    let chunks = read_chunks(&path);
    assert_eq!(
        rrd::hand_episodes(&chunks),
        BTreeSet::from([0, 1]),
        "both demos are in the recording"
    );
}

/// Runs the experiment `exp` into `dir/results`, its cells' first `trials` trials recorded
/// beside `sink`'s: the cells' results, the log's lines and how many trials were reported.
fn run_recorded_experiment(
    exp: std::path::PathBuf,
    dir: &std::path::Path,
    sink: RerunSink,
    trials: usize,
) -> (Vec<kisgmm_core::CellResult>, Vec<String>, usize) {
    use kisgmm_session::{ExperimentSpec, JobEvent, JobOutcome, JobSpec, Session};
    let spec = JobSpec::Experiment(ExperimentSpec {
        file: exp,
        quick: false,
        out: Some(dir.join("results")),
        work: None,
        workers: 1,
        max_stages: None,
        rerun: Some(sink),
        rerun_trials: trials,
    });
    let mut job = Session::simulated().start_detached(spec).unwrap();
    let (mut logs, mut trials_run) = (Vec::new(), 0);
    while !job.is_over() {
        match job.next_event(std::time::Duration::from_secs(60)) {
            Some(JobEvent::Log(l)) => logs.push(l),
            Some(JobEvent::Protocol(kisgmm_core::ProtocolEvent::Trial { .. })) => trials_run += 1,
            _ => {}
        }
    }
    let Ok(JobOutcome::Experiment { cells, .. }) = job.wait() else {
        panic!("the experiment failed: {logs:?}");
    };
    (cells, logs, trials_run)
}

#[test]
fn an_experiment_records_the_first_trials_of_every_cell_each_its_own_recording() {
    use kisgmm_core::{Cell, Stage};
    use kisgmm_session::cell_sink;
    let dir = tempfile::tempdir().unwrap();
    let exp = kisgmm_tests::button_experiment(
        dir.path(),
        "cells",
        "scenes = [\"A\", \"B\"]\nmodels = [\"gmm\", \"key-gmm\"]\ncurves = []\n",
    );
    let file = dir.path().join("recordings/cells.rrd");
    let sink = RerunSink::Save(file.clone());
    let (cells, logs, _) = run_recorded_experiment(exp, dir.path(), sink.clone(), 2);
    assert_eq!(cells.len(), 4);
    // The experiment's own recording holds the cells' figures.
    let chunks = read_chunks(&file);
    assert!(chunks.iter().any(|c| c.entity_path().to_string().starts_with("/cells")));

    for c in &cells {
        let cell = Cell {
            skill: c.skill,
            seed: c.seed,
            model: c.model,
            scene: c.scene.clone(),
            displacement: c.displacement,
        };
        let id = Stage::Cell(cell).id();
        let RerunSink::Save(path) = cell_sink(&sink, &id) else {
            unreachable!()
        };
        let rel = id.as_str().trim_start_matches("cells/");
        assert_eq!(path, dir.path().join(format!("recordings/cells-cells/{rel}.rrd")));
        assert!(
            logs.iter().any(|l| l.contains(&path.display().to_string())),
            "no line names {}: {logs:?}",
            path.display()
        );
        let chunks = read_chunks(&path);
        let mut wanted = vec![paths::HAND, paths::TRAJECTORY, paths::EPISODE_SUCCESS];
        // What drove the scene: the skill's components, or the agent's decisions and KEY.
        match c.model.name() {
            "gmm" => wanted.push(paths::SKILL_COMPONENTS),
            _ => wanted.extend([paths::SAC_DECISIONS, paths::KEY_HEATMAP, paths::WRIST_RGB]),
        }
        let entities = entities_holding(&chunks, &wanted);
        assert!(
            entities.iter().any(|e| e.starts_with(&format!("/{}/", paths::SCENE))),
            "{id:?}: no scene in {entities:?}"
        );
        // The first two of the cell's three trials, each its own episode.
        assert_eq!(rrd::hand_episodes(&chunks), BTreeSet::from([0, 1]), "{id:?}");
    }
}

#[test]
fn a_cell_whose_recording_cannot_be_made_runs_unrecorded_and_the_experiment_keeps_its_result() {
    let dir = tempfile::tempdir().unwrap();
    let exp = kisgmm_tests::button_experiment(
        dir.path(),
        "blocked",
        "scenes = [\"A\"]\nmodels = [\"gmm\"]\ncurves = []\n",
    );
    // A file where the cells' folder would go: no cell recording can be made there.
    std::fs::create_dir_all(dir.path().join("recordings")).unwrap();
    std::fs::write(dir.path().join("recordings/blocked-cells"), "in the way").unwrap();
    let sink = RerunSink::Save(dir.path().join("recordings/blocked.rrd"));
    let (cells, logs, trials_run) = run_recorded_experiment(exp, dir.path(), sink, 1);
    assert_eq!(cells.len(), 1);
    assert_eq!(trials_run, 3, "the cell ran all its trials");
    assert!(
        logs.iter().any(|l| l.contains("runs unrecorded")),
        "the log says why the cell is not recorded: {logs:?}"
    );
    // The experiment's own recording is there.
    assert!(dir.path().join("recordings/blocked.rrd").is_file());
}
