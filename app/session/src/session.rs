//! A session: the scenes it works in, an optional workspace, and the jobs it started.
use std::sync::Arc;

use kisgmm_core::Workbench;
use kisgmm_sims::SimWorkbench;

use crate::error::Result;
use crate::job::{JobEvent, JobHandle, JobId, JobSpec};
use crate::workspace::Workspace;

/// What every front-end holds: the scenes, the workspace, the jobs.
pub struct Session {
    bench: Arc<dyn Workbench>,
    workspace: Option<Workspace>,
    jobs: Vec<JobHandle>,
    next_id: JobId,
}

impl Session {
    pub fn new(bench: Arc<dyn Workbench>) -> Session {
        Session {
            bench,
            workspace: None,
            jobs: Vec::new(),
            next_id: 1,
        }
    }

    /// A session over the simulated scenes (`layouts/`).
    pub fn simulated() -> Session {
        Session::new(Arc::new(SimWorkbench::default()))
    }

    pub fn with_workspace(mut self, workspace: Workspace) -> Session {
        self.workspace = Some(workspace);
        self
    }

    pub fn workspace(&self) -> Option<&Workspace> {
        self.workspace.as_ref()
    }

    pub fn bench(&self) -> &Arc<dyn Workbench> {
        &self.bench
    }

    /// Starts `spec` in the background and keeps its handle; returns its id.
    pub fn start(&mut self, spec: JobSpec) -> Result<JobId> {
        let id = self.next_id;
        self.next_id += 1;
        self.jobs.push(JobHandle::start(id, spec, self.bench.clone())?);
        Ok(id)
    }

    /// Starts `spec` and hands its handle to the caller (a command-line verb waiting on it).
    pub fn start_detached(&mut self, spec: JobSpec) -> Result<JobHandle> {
        let id = self.next_id;
        self.next_id += 1;
        JobHandle::start(id, spec, self.bench.clone())
    }

    pub fn jobs(&self) -> &[JobHandle] {
        &self.jobs
    }

    pub fn job(&self, id: JobId) -> Option<&JobHandle> {
        self.jobs.iter().find(|j| j.id() == id)
    }

    /// Asks job `id` to stop (it leaves its run resumable).
    pub fn cancel(&self, id: JobId) {
        if let Some(j) = self.job(id) {
            j.cancel();
        }
    }

    fn job_mut(&mut self, id: JobId) -> Option<&mut JobHandle> {
        self.jobs.iter_mut().find(|j| j.id() == id)
    }

    /// Asks job `id` to wait at its next episode, trial or stage, keeping its state.
    pub fn pause(&mut self, id: JobId) {
        if let Some(j) = self.job_mut(id) {
            j.pause();
        }
    }

    /// Lets paused job `id` go on.
    pub fn resume(&mut self, id: JobId) {
        if let Some(j) = self.job_mut(id) {
            j.resume();
        }
    }

    /// The events every job sent since the last call, never waiting.
    pub fn poll(&mut self) -> Vec<(JobId, JobEvent)> {
        let mut out = Vec::new();
        for j in &mut self.jobs {
            let id = j.id();
            out.extend(j.poll().into_iter().map(|e| (id, e)));
        }
        out
    }

    /// Jobs still running.
    pub fn running(&self) -> usize {
        self.jobs.iter().filter(|j| !j.is_over()).count()
    }

    /// Forgets the jobs that are over.
    pub fn clear_finished(&mut self) {
        self.jobs.retain(|j| !j.is_over());
    }
}
