//! Stopping and pausing long work from another thread: training, evaluations, recording,
//! experiments check a shared token between units of work (an episode, a trial, a stage).
//! Cancelled, they stop with [`Error::Cancelled`](crate::Error::Cancelled), leaving what they
//! finished on disk; paused, they wait at that check until resumed (or cancelled), holding
//! everything in memory, so a paused training run continues with the same replay buffer,
//! optimiser state and random streams as if it had never stopped.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::Duration;

use crate::error::{Error, Result};

#[derive(Debug, Default)]
struct Flags {
    cancelled: AtomicBool,
    /// Guarded by a mutex so that a waiting worker cannot miss a resume or a cancel.
    paused: Mutex<bool>,
    wake: Condvar,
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
        *self.lock() = true;
    }

    /// Lets paused work go on.
    pub fn resume(&self) {
        *self.lock() = false;
        self.0.wake.notify_all();
    }

    pub fn is_paused(&self) -> bool {
        *self.lock()
    }

    /// `Err(Error::Cancelled)` once cancelled; while paused, waits here until resumed or
    /// cancelled.
    pub fn check(&self) -> Result<()> {
        let mut paused = self.lock();
        loop {
            if self.is_cancelled() {
                return Err(Error::Cancelled);
            }
            if !*paused {
                return Ok(());
            }
            // The timeout only bounds a wait that a notify should always end.
            paused = self
                .0
                .wake
                .wait_timeout(paused, Duration::from_millis(200))
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// The pause flag; a worker that panicked while holding it left a plain bool behind,
    /// which is still right.
    fn lock(&self) -> std::sync::MutexGuard<'_, bool> {
        self.0.paused.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_paused_check_waits_until_resumed() {
        use std::sync::atomic::AtomicBool;
        let token = CancelToken::new();
        token.pause();
        let entered = Arc::new(AtomicBool::new(false));
        let worker = {
            let (token, entered) = (token.clone(), entered.clone());
            std::thread::spawn(move || {
                entered.store(true, Ordering::SeqCst);
                token.check()
            })
        };
        while !entered.load(Ordering::SeqCst) {
            std::thread::yield_now();
        }
        // The worker is at its check (or about to be): paused, it is still there later.
        std::thread::sleep(Duration::from_millis(150));
        assert!(!worker.is_finished(), "a paused check returned before resume");
        let resumed = Instant::now();
        token.resume();
        worker.join().unwrap().unwrap();
        assert!(
            resumed.elapsed() < Duration::from_secs(1),
            "resume woke the worker late"
        );
        assert!(!token.is_paused());
    }

    #[test]
    fn cancelling_a_paused_worker_ends_its_wait_with_cancelled() {
        let token = CancelToken::new();
        token.pause();
        let worker = {
            let token = token.clone();
            std::thread::spawn(move || token.check())
        };
        std::thread::sleep(Duration::from_millis(50));
        token.cancel();
        assert!(matches!(worker.join().unwrap(), Err(Error::Cancelled)));
    }

    #[test]
    fn an_unpaused_token_checks_at_once() {
        let token = CancelToken::new();
        assert!(token.check().is_ok());
        token.cancel();
        assert!(matches!(token.check(), Err(Error::Cancelled)));
    }
}
