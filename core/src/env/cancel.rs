//! Stopping and pausing long work from another thread: training, evaluations, recording,
//! experiments check a shared token between units of work (an episode, a trial, a stage).
//! Cancelled, they stop with [`Error::Cancelled`](crate::Error::Cancelled), leaving what they
//! finished on disk; paused, they wait at that check until resumed (or cancelled), holding
//! everything in memory, so a paused training run continues with the same replay buffer,
//! optimiser state and random streams as if it had never stopped.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

/// How long a paused worker sleeps before it looks at the flags again by itself: a resume or
/// a cancel wakes it at once, so this only bounds a wake-up that went missing.
const RECHECK: Duration = Duration::from_secs(5);

#[derive(Debug, Default)]
struct Flags {
    cancelled: AtomicBool,
    /// Guarded by a mutex so that a waiting worker cannot miss a resume or a cancel.
    pause: Mutex<PauseState>,
    wake: Condvar,
}

#[derive(Debug, Default)]
struct PauseState {
    paused: bool,
    /// Workers waiting at a check now, since when one first did, and the time any worker
    /// waited before that (while workers overlap, the time is counted once).
    waiting: usize,
    since: Option<Instant>,
    waited: Duration,
}

impl PauseState {
    fn leave(&mut self) {
        self.waiting = self.waiting.saturating_sub(1);
        if self.waiting == 0 {
            if let Some(t) = self.since.take() {
                self.waited += t.elapsed();
            }
        }
    }
}

/// A flag one side raises and long work checks; clones share it.
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<Flags>);

impl CancelToken {
    pub fn new() -> CancelToken {
        CancelToken::default()
    }

    /// Asks the work to stop at its next check (a paused worker stops at once).
    pub fn cancel(&self) {
        self.0.cancelled.store(true, Ordering::SeqCst);
        let _guard = self.lock();
        self.0.wake.notify_all();
    }

    pub fn is_cancelled(&self) -> bool {
        self.0.cancelled.load(Ordering::SeqCst)
    }

    /// Asks the work to wait at its next check until [`resume`](Self::resume).
    pub fn pause(&self) {
        self.lock().paused = true;
    }

    /// Lets paused work go on.
    pub fn resume(&self) {
        self.lock().paused = false;
        self.0.wake.notify_all();
    }

    pub fn is_paused(&self) -> bool {
        self.lock().paused
    }

    /// Whether a worker is waiting at a check now (the pause has taken hold).
    pub fn is_waiting(&self) -> bool {
        self.lock().waiting > 0
    }

    /// The time work has spent waiting at its checks, so far: what a clock of the work's own
    /// leaves out, so that a paused run's wall time is what it would have been unpaused.
    pub fn waited(&self) -> Duration {
        let s = self.lock();
        s.waited + s.since.map_or(Duration::ZERO, |t| t.elapsed())
    }

    /// `Err(Error::Cancelled)` once cancelled; while paused, waits here until resumed or
    /// cancelled.
    pub fn check(&self) -> Result<()> {
        let mut s = self.lock();
        let mut counted = false;
        loop {
            let cancelled = self.is_cancelled();
            if cancelled || !s.paused {
                if counted {
                    s.leave();
                }
                return if cancelled { Err(Error::Cancelled) } else { Ok(()) };
            }
            if !counted {
                counted = true;
                s.waiting += 1;
                if s.waiting == 1 {
                    s.since = Some(Instant::now());
                }
            }
            s = self
                .0
                .wake
                .wait_timeout(s, RECHECK)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// The pause state; a worker that panicked while holding it left plain values behind,
    /// which are still right.
    fn lock(&self) -> std::sync::MutexGuard<'_, PauseState> {
        self.0.pause.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A worker checking `token` once; it gives the check's result and when it came back.
    fn worker(token: &CancelToken) -> std::thread::JoinHandle<(Result<()>, Instant)> {
        let token = token.clone();
        std::thread::spawn(move || {
            let r = token.check();
            (r, Instant::now())
        })
    }

    fn until_waiting(token: &CancelToken) {
        let t = Instant::now();
        while !token.is_waiting() {
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "the worker never reached its check"
            );
            std::thread::yield_now();
        }
    }

    #[test]
    fn a_paused_check_waits_until_resumed_and_resume_wakes_it_at_once() {
        let token = CancelToken::new();
        token.pause();
        let w = worker(&token);
        until_waiting(&token);
        std::thread::sleep(Duration::from_millis(150));
        assert!(!w.is_finished(), "a paused check returned before resume");
        let resumed = Instant::now();
        token.resume();
        let (r, woke) = w.join().unwrap();
        r.unwrap();
        // Woken by the resume, not by the wait's own timeout (seconds).
        assert!(
            woke - resumed < Duration::from_millis(500),
            "woke {:?} after resume",
            woke - resumed
        );
        assert!(!token.is_paused() && !token.is_waiting());
        // The time waited is counted, once.
        let waited = token.waited();
        assert!(
            waited >= Duration::from_millis(150) && waited < Duration::from_secs(2),
            "{waited:?}"
        );
    }

    #[test]
    fn cancelling_a_paused_worker_ends_its_wait_with_cancelled_at_once() {
        let token = CancelToken::new();
        token.pause();
        let w = worker(&token);
        until_waiting(&token);
        let cancelled = Instant::now();
        token.cancel();
        let (r, woke) = w.join().unwrap();
        assert!(matches!(r, Err(Error::Cancelled)));
        assert!(
            woke - cancelled < Duration::from_millis(500),
            "woke {:?} after cancel",
            woke - cancelled
        );
        assert!(!token.is_waiting());
    }

    #[test]
    fn an_unpaused_token_checks_at_once_and_counts_no_wait() {
        let token = CancelToken::new();
        assert!(token.check().is_ok());
        assert_eq!(token.waited(), Duration::ZERO);
        token.cancel();
        assert!(matches!(token.check(), Err(Error::Cancelled)));
    }
}
