//! How a command-line verb runs a job: start it through the session, show its progress as a
//! bar and its events as lines, and give back its outcome (or its error, with the file and
//! field at fault).
use std::time::Duration;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use kisgmm_session::{JobEvent, JobOutcome, JobSpec, Session};

/// Runs `spec` to its end, calling `show` with every event and the progress bar (print
/// through `bar.suspend` so lines do not tear the bar).
pub fn follow(spec: JobSpec, show: &mut dyn FnMut(&JobEvent, &ProgressBar)) -> Result<JobOutcome> {
    let mut job = Session::simulated().start_detached(spec)?;
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {prefix} [{elapsed}<{eta}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    while !job.is_over() {
        let Some(e) = job.next_event(Duration::from_millis(200)) else {
            bar.tick();
            continue;
        };
        if let JobEvent::Progress { done, total, unit } = &e {
            bar.set_length(*total as u64);
            bar.set_position(*done as u64);
            bar.set_prefix(unit.name());
        }
        show(&e, &bar);
    }
    bar.finish_and_clear();
    Ok(job.wait()?)
}

/// Prints a line above the bar.
pub fn line(bar: &ProgressBar, text: impl AsRef<str>) {
    bar.suspend(|| println!("{}", text.as_ref()));
}
