//! Watching an evaluation live: the job's simulated scene renders what a front-end asks for
//! (its orbit camera and size) after every control step and sends it as a frame, at the
//! control rate, with KEY's latest view and the ground truth the harness keeps.
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kisgmm_core::{Action, CameraFrame, Env, KeyView, KeyWatch, Observation, ResetOptions, StepResult};
use kisgmm_sims::{CameraKind, SimEnv};

use crate::job::{Emitter, JobEvent};
use crate::live::{OrbitCamera, RenderedView, View};

/// What the watching front-end wants drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WatchRequest {
    pub orbit: OrbitCamera,
    pub width: u32,
    pub height: u32,
    /// Play at the control rate (a person watches); false runs as fast as it can.
    pub real_time: bool,
}

/// A front-end's handle on a watched evaluation: it sets the camera while frames come.
#[derive(Clone, Debug)]
pub struct Watch(Arc<Mutex<WatchRequest>>);

impl PartialEq for Watch {
    fn eq(&self, other: &Watch) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl Watch {
    pub fn new(request: WatchRequest) -> Watch {
        Watch(Arc::new(Mutex::new(request)))
    }

    pub fn request(&self) -> WatchRequest {
        *self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn set(&self, request: WatchRequest) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = request;
    }
}

/// One control step of a watched episode.
#[derive(Clone, Debug)]
pub struct LiveFrame {
    /// The episode (from 0) and its control step (0 after the reset).
    pub trial: usize,
    pub step: usize,
    pub orbit: RenderedView,
    pub wrist: Option<CameraFrame>,
    pub ee_pos_in_world: [f64; 3],
    /// The reference point (the harness's; the agent never sees it).
    pub ground_truth_in_world: Option<[f64; 3]>,
    pub key: KeyView,
    pub success: bool,
}

/// A frame as an event carries it: shared, compared by identity.
#[derive(Clone)]
pub struct FrameRef(pub Arc<LiveFrame>);

impl PartialEq for FrameRef {
    fn eq(&self, other: &FrameRef) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl std::fmt::Debug for FrameRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "frame of trial {} step {}", self.0.trial, self.0.step)
    }
}

/// The scene of a watched evaluation: `SimEnv` sending a frame per step.
pub(crate) struct WatchedEnv {
    pub env: SimEnv,
    pub watch: Watch,
    pub key: KeyWatch,
    pub emit: Emitter,
    trial: Option<usize>,
    step: usize,
    last: Instant,
}

impl WatchedEnv {
    pub fn new(env: SimEnv, watch: Watch, key: KeyWatch, emit: Emitter) -> WatchedEnv {
        WatchedEnv {
            env,
            watch,
            key,
            emit,
            trial: None,
            step: 0,
            last: Instant::now(),
        }
    }

    fn send(&mut self, obs: &Observation, success: bool) -> kisgmm_core::Result<()> {
        let r = self.watch.request();
        if r.real_time {
            let period = Duration::from_secs_f64(1.0 / self.env.control_hz());
            if let Some(rest) = period.checked_sub(self.last.elapsed()) {
                std::thread::sleep(rest);
            }
        }
        self.last = Instant::now();
        let cam = r.orbit.model(r.width.max(1), r.height.max(1));
        let frame = self.env.render_view_from(&cam, false)?;
        let orbit = RenderedView {
            view: View::Orbit,
            frame,
            far_m: cam.far_m,
        };
        let wrist = match &obs.wrist {
            Some(f) => Some(f.clone()),
            None => Some(self.env.render_view(CameraKind::Wrist)?),
        };
        self.emit.send(JobEvent::Frame(FrameRef(Arc::new(LiveFrame {
            trial: self.trial.unwrap_or(0),
            step: self.step,
            orbit,
            wrist,
            ee_pos_in_world: obs.ee_pos_in_world,
            ground_truth_in_world: obs.ref_point_in_world,
            key: self.key.latest(),
            success,
        }))));
        Ok(())
    }
}

impl Env for WatchedEnv {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<Observation> {
        let obs = self.env.reset(seed, options)?;
        self.trial = Some(self.trial.map_or(0, |t| t + 1));
        self.step = 0;
        self.send(&obs, false)?;
        Ok(obs)
    }

    fn step(&mut self, action: &Action) -> kisgmm_core::Result<StepResult> {
        let r = self.env.step(action)?;
        self.step += 1;
        self.send(&r.observation, r.success)?;
        Ok(r)
    }

    fn control_hz(&self) -> f64 {
        self.env.control_hz()
    }

    fn max_steps(&self) -> usize {
        self.env.max_steps()
    }

    fn wrist_frame(&mut self) -> kisgmm_core::Result<Option<CameraFrame>> {
        self.env.wrist_frame()
    }
}

impl crate::recording::SceneView for WatchedEnv {
    fn scene_parts(&self) -> Vec<kisgmm_sims::ScenePart> {
        self.env.scene_parts()
    }

    fn sim_time_secs(&self) -> f64 {
        self.env.time_secs()
    }
}
