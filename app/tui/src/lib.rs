//! The kisgmm terminal workbench for the robot PC over SSH: ratatui screens for jobs, teleop and recording, keypoint marking, training, transfer, datasets and the robot, over the session layer.
//!
//! `App` holds the state and takes keys and job events (`app.rs`); `ui::render` draws it, a
//! pure function of the state (`ui.rs`); the loop here owns the terminal: raw mode and the
//! alternate screen, restored on exit, on a panic and on Ctrl-C (a key in raw mode), and a
//! redraw only when something changed, at most ten times a second, so a slow link carries
//! only what changed.
mod app;
#[cfg(unix)]
mod stderr;
mod ui;

#[cfg(test)]
mod tests;

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

pub use app::{App, PolicyChoice, RerunChoice, Screen};
pub use ui::render;

use ratatui::crossterm::event::{self, Event, KeyEventKind};

/// Everything that can go wrong in kisgmm-tui.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Session(#[from] kisgmm_session::Error),
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The shortest time between two redraws.
pub const MIN_REDRAW: Duration = Duration::from_millis(100);

/// Runs the terminal workbench over the workspace at `workspace` until `q` or Ctrl-C; its
/// rerun toggle's `connect` sends to the viewer at `rerun_addr`.
pub fn run(workspace: &Path, project: &Path, rerun_addr: &str) -> Result<()> {
    let mut app = App::new(workspace, project)?;
    app.rerun_addr = rerun_addr.to_string();
    // What libraries write to stderr goes to the workspace's log and the status line while
    // the screen is ours (see stderr.rs). A workspace whose log cannot be written (read-only,
    // say) still opens, with stderr left on the terminal and a notice saying so.
    #[cfg(unix)]
    let capture = match stderr::StderrCapture::start(&app.ws.log_file("tui-stderr.log")) {
        Ok(c) => Some(c),
        Err(e) => {
            app.stderr_not_captured(&format!("{}: {e}", app.ws.log_file("tui-stderr.log").display()));
            None
        }
    };
    #[cfg(unix)]
    let saved_stderr = capture.as_ref().map(stderr::StderrCapture::saved);
    // Raw mode on the alternate screen, restored on the way out and by a panic of this
    // thread. Not ratatui's own init: its hook restores the terminal on a panic of any
    // thread, and a job's panic (caught, reported as a failed job) would leave the workbench
    // drawing on a cooked terminal.
    // A job's panic is caught and shown as the job's failure: its message is not printed
    // over the screen. The hook in place before comes back once the workbench is gone.
    let guard = PanicGuard::new(move || {
        // The message goes to the terminal, not the log.
        #[cfg(unix)]
        if let Some(saved) = saved_stderr {
            stderr::restore_stderr(saved);
        }
        ratatui::restore();
    });
    let previous: std::sync::Arc<dyn Fn(&std::panic::PanicHookInfo<'_>) + Send + Sync> =
        std::sync::Arc::from(std::panic::take_hook());
    let during = previous.clone();
    std::panic::set_hook(Box::new(move |info| {
        if guard.on_panic() {
            during(info);
        }
    }));
    #[cfg(unix)]
    let mut outside = || capture.as_ref().map(stderr::StderrCapture::lines).unwrap_or_default();
    #[cfg(not(unix))]
    let mut outside = Vec::new;
    let result = enter().and_then(|mut terminal| event_loop(&mut terminal, &mut app, &mut outside));
    ratatui::restore();
    drop(std::panic::take_hook());
    std::panic::set_hook(Box::new(move |info| previous(info)));
    #[cfg(unix)]
    if let Some(capture) = capture {
        let log = capture.log().to_path_buf();
        let late = capture.finish(Duration::from_millis(200));
        // Said once the terminal is back: what came in after the last redraw.
        for line in &late {
            eprintln!("{line}");
        }
        if app.stderr_lines > 0 || !late.is_empty() {
            eprintln!(
                "kisgmm tui: {} line(s) written to stderr while the workbench ran are in {}",
                app.stderr_lines + late.len(),
                log.display()
            );
        }
    }
    result
}

/// The terminal in raw mode on the alternate screen.
fn enter() -> Result<ratatui::DefaultTerminal> {
    use ratatui::crossterm::{execute, terminal};
    terminal::enable_raw_mode()?;
    execute!(std::io::stdout(), terminal::EnterAlternateScreen)?;
    Ok(ratatui::Terminal::new(ratatui::backend::CrosstermBackend::new(
        std::io::stdout(),
    ))?)
}

/// What a panic does to the terminal: restores it when the panic is the UI thread's own (the
/// loop is gone, the message must be readable), not when a job's thread panics (the job fails
/// and says why in its log; the screen stays as it is).
pub struct PanicGuard<F> {
    ui_thread: std::thread::ThreadId,
    restore: F,
}

impl<F: Fn() + Send + Sync + 'static> PanicGuard<F> {
    /// A guard for the calling thread.
    pub fn new(restore: F) -> PanicGuard<F> {
        PanicGuard {
            ui_thread: std::thread::current().id(),
            restore,
        }
    }

    /// Called by the panic hook, on the panicking thread: whether the panic was the UI
    /// thread's (the terminal is restored, and its message is to be printed).
    pub fn on_panic(&self) -> bool {
        let ours = std::thread::current().id() == self.ui_thread;
        if ours {
            (self.restore)();
        }
        ours
    }
}

/// The loop: draws when something changed, takes keys, the jobs' events and `outside`'s lines
/// (what the process wrote to stderr meanwhile).
fn event_loop<B: ratatui::backend::Backend>(
    terminal: &mut ratatui::Terminal<B>,
    app: &mut App,
    outside: &mut dyn FnMut() -> Vec<String>,
) -> Result<()>
where
    Error: From<B::Error>,
{
    let mut dirty = true;
    let mut last_draw = Instant::now() - MIN_REDRAW;
    while !app.quit {
        if dirty && last_draw.elapsed() >= MIN_REDRAW {
            terminal.draw(|f| render(f, app))?;
            dirty = false;
            last_draw = Instant::now();
        }
        let wait = if dirty {
            MIN_REDRAW.saturating_sub(last_draw.elapsed())
        } else {
            Duration::from_millis(200)
        };
        if event::poll(wait)? {
            match event::read()? {
                Event::Key(k) if k.kind != KeyEventKind::Release => {
                    app.key(k);
                    dirty = true;
                }
                Event::Resize(..) => dirty = true,
                _ => {}
            }
        }
        dirty |= app.tick();
        for line in outside() {
            app.stderr_line(&line);
            dirty = true;
        }
    }
    Ok(())
}

/// A writer that counts what goes through it (and drops it); clones share the count.
#[derive(Clone, Default)]
pub struct Counter(std::sync::Arc<std::sync::atomic::AtomicU64>);

impl Counter {
    pub fn bytes(&self) -> u64 {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl Write for Counter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.fetch_add(buf.len() as u64, std::sync::atomic::Ordering::Relaxed);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Bytes the dashboard writes per second with `app`'s jobs running, measured for `secs`
/// through the crossterm backend of a `width` x `height` terminal, redrawn as the loop does
/// (on change, at most every [`MIN_REDRAW`]).
pub fn dashboard_bytes_per_sec(app: &mut App, width: u16, height: u16, secs: f64) -> Result<(f64, u64)> {
    use ratatui::backend::CrosstermBackend;
    app.screen = Screen::Dashboard;
    let counter = Counter::default();
    let backend = CrosstermBackend::new(counter.clone());
    let mut terminal = ratatui::Terminal::with_options(
        backend,
        ratatui::TerminalOptions {
            viewport: ratatui::Viewport::Fixed(ratatui::layout::Rect::new(0, 0, width, height)),
        },
    )?;
    terminal.draw(|f| render(f, app))?;
    let start_bytes = counter.bytes();
    let started = Instant::now();
    let mut draws = 0;
    let mut last_draw = Instant::now();
    let mut dirty = false;
    while started.elapsed().as_secs_f64() < secs {
        dirty |= app.tick();
        if dirty && last_draw.elapsed() >= MIN_REDRAW {
            terminal.draw(|f| render(f, app))?;
            draws += 1;
            dirty = false;
            last_draw = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let bytes = counter.bytes() - start_bytes;
    Ok((bytes as f64 / started.elapsed().as_secs_f64(), draws))
}
