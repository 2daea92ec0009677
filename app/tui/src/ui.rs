//! Drawing the terminal workbench from its state: a pure function of `App`, laid out for
//! 80x24 and up. Images are drawn in half blocks (two pixels per cell, top as the character's
//! colour, bottom as its background).
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Borders, Cell, Chart, Dataset, Gauge, GraphType, List, ListItem, ListState, Paragraph, Row, Sparkline,
    Table, Tabs, Wrap,
};

use kisgmm_session::types::wilson_interval;
use kisgmm_session::{JobKind, JobStatus, JobView, RenderedView, TeleopFrame};

use crate::app::{App, Screen};

const TRUTH: Color = Color::Rgb(60, 220, 90);
const MARKED: Color = Color::Rgb(255, 80, 200);
const CURSOR: Color = Color::Rgb(255, 255, 0);

/// Draws the whole screen.
pub fn render(f: &mut Frame, app: &App) {
    let help_text = format!("q quit  F1-F{}  ^r rerun | {}", Screen::ALL.len(), app.screen.keys());
    // The keys are what a user reads first on a screen: where they do not fit the width
    // (a screen's keys at 80 columns), they take a second line rather than being cut.
    let help_rows = if help_text.chars().count() > usize::from(f.area().width) {
        2
    } else {
        1
    };
    let [tabs, body, status, help] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(8),
        Constraint::Length(1),
        Constraint::Length(help_rows),
    ])
    .areas(f.area());
    let titles: Vec<Line> = Screen::ALL
        .iter()
        .enumerate()
        .map(|(i, s)| Line::from(format!("F{} {}", i + 1, s.title())))
        .collect();
    let selected = Screen::ALL.iter().position(|s| *s == app.screen).unwrap_or(0);
    f.render_widget(
        Tabs::new(titles)
            .select(selected)
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED))
            // Seven tabs fit 80 columns (79) as padded titles side by side; with a divider
            // between them as well they would take 85.
            .divider(""),
        tabs,
    );
    match app.screen {
        Screen::Dashboard => dashboard(f, body, app),
        Screen::Teleop => teleop(f, body, app),
        Screen::Keypoint => keypoint(f, body, app),
        Screen::Train => train(f, body, app),
        Screen::Transfer => transfer(f, body, app),
        Screen::Datasets => datasets(f, body, app),
        Screen::Robot => robot(f, body, app),
    }
    let running = app.session.running();
    let notice = app.notices.back().map_or(String::new(), |(e, m)| {
        format!("{}{m}", if *e { "error: " } else { "" })
    });
    let color = if app.notices.back().is_some_and(|(e, _)| *e) {
        Color::Red
    } else {
        Color::Gray
    };
    f.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled(format!("{running} running | "), Style::default().fg(Color::Cyan)),
            Span::styled(
                format!("rerun {} | ", app.rerun.name()),
                Style::default().fg(if app.rerun == crate::app::RerunChoice::Off {
                    Color::DarkGray
                } else {
                    Color::Magenta
                }),
            ),
            Span::styled(notice, Style::default().fg(color)),
        ])),
        status,
    );
    f.render_widget(
        Paragraph::new(help_text)
            .wrap(Wrap { trim: true })
            .style(Style::default().fg(Color::DarkGray)),
        help,
    );
}

fn duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s % 3600 / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

fn status_style(v: &JobView) -> Style {
    match v.status {
        JobStatus::Running => Style::default().fg(Color::Cyan),
        JobStatus::Paused => Style::default().fg(Color::Magenta),
        JobStatus::Finished => Style::default().fg(Color::Green),
        JobStatus::Failed(_) => Style::default().fg(Color::Red),
        JobStatus::Cancelled => Style::default().fg(Color::Yellow),
    }
}

/// A job in two lines: its title with a sparkline of its curve, and its progress with times
/// and the latest success.
fn job_rows(f: &mut Frame, area: Rect, v: &JobView, selected: bool) {
    let [row, gauge] = Layout::vertical([Constraint::Length(1), Constraint::Length(1)]).areas(area);
    // The curve's latest points, one cell each, beside the title of every job that has one.
    let spark_w = if v.curve.is_empty() {
        0
    } else {
        (v.curve.len() as u16).min(16) + 1
    };
    let [title, spark] = Layout::horizontal([Constraint::Min(10), Constraint::Length(spark_w)]).areas(row);
    if spark_w > 0 {
        let data: Vec<u64> = v
            .curve
            .iter()
            .rev()
            .take(usize::from(spark_w - 1))
            .rev()
            .map(|p| (p.success_rate * 100.0).round() as u64)
            .collect();
        let [_, cells] = Layout::horizontal([Constraint::Length(1), Constraint::Min(1)]).areas(spark);
        f.render_widget(
            Sparkline::default()
                .data(&data)
                .max(100)
                .style(Style::default().fg(Color::Green)),
            cells,
        );
    }
    let mark = if selected { "> " } else { "  " };
    f.render_widget(
        Paragraph::new(Line::from(vec![
            Span::raw(mark),
            Span::styled(format!("{:<9}", v.status_label()), status_style(v)),
            Span::raw(v.title.clone()),
        ])),
        title,
    );
    let [g, tail] = Layout::horizontal([Constraint::Percentage(45), Constraint::Percentage(55)]).areas(gauge);
    let ratio = match v.status {
        JobStatus::Finished => v.fraction().unwrap_or(1.0),
        _ => v.fraction().unwrap_or(0.0),
    };
    let label = match v.progress {
        Some((d, t, u)) => format!("{d}/{t} {}", u.name()),
        None => v.phase.clone(),
    };
    f.render_widget(
        Gauge::default()
            .ratio(ratio.clamp(0.0, 1.0))
            .label(label)
            .gauge_style(Style::default().fg(Color::Blue)),
        g,
    );
    let left = v
        .remaining_secs()
        .map_or(String::new(), |s| format!(" left {}", duration(s)));
    let success = v
        .last_success()
        .map_or(String::new(), |s| format!("  success {:.0}%", s * 100.0));
    f.render_widget(
        Paragraph::new(format!(" {}{left}{success}", duration(v.elapsed_secs))),
        tail,
    );
}

fn dashboard(f: &mut Frame, area: Rect, app: &App) {
    let jobs = app.session.jobs();
    let [list, detail] = Layout::vertical([Constraint::Percentage(55), Constraint::Percentage(45)]).areas(area);
    let block = Block::default()
        .borders(Borders::ALL)
        .title(format!("jobs ({})", jobs.len()));
    let inner = block.inner(list);
    f.render_widget(block, list);
    if jobs.is_empty() {
        f.render_widget(
            Paragraph::new("no jobs yet: start one on Train (F4) or Transfer (F5)")
                .style(Style::default().fg(Color::DarkGray)),
            inner,
        );
    }
    let per = 2u16;
    let shown = (inner.height / per) as usize;
    let first = app.job_index.saturating_sub(shown.saturating_sub(1));
    for (row, (i, j)) in jobs.iter().enumerate().skip(first).take(shown).enumerate() {
        let r = Rect {
            x: inner.x,
            y: inner.y + row as u16 * per,
            width: inner.width,
            height: per,
        };
        job_rows(f, r, j.view(), i == app.job_index);
    }
    let Some(j) = jobs.get(app.job_index) else {
        // The pane stays where a job's curve and events will be, so the screen does not
        // change shape when the first job starts.
        f.render_widget(
            Paragraph::new("the selected job's success curve and events appear here")
                .style(Style::default().fg(Color::DarkGray))
                .block(Block::default().borders(Borders::ALL).title("log")),
            detail,
        );
        return;
    };
    let v = j.view();
    let [spark, log] = Layout::vertical([Constraint::Length(3), Constraint::Min(1)]).areas(detail);
    let data: Vec<u64> = v
        .curve
        .iter()
        .map(|p| (p.success_rate * 100.0).round() as u64)
        .collect();
    f.render_widget(
        Sparkline::default()
            .block(
                Block::default()
                    .borders(Borders::LEFT | Borders::RIGHT | Borders::TOP)
                    .title("success by evaluation"),
            )
            .data(&data)
            .max(100)
            .style(Style::default().fg(Color::Green)),
        spark,
    );
    let lines: Vec<Line> = v
        .log
        .iter()
        .rev()
        .take(log.height.saturating_sub(2) as usize)
        .rev()
        .map(|l| Line::from(l.clone()))
        .collect();
    f.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title("log")),
        log,
    );
}

/// The RGB image as half-block lines fitted into `w` x `h` cells, with `marks` (pixel, colour)
/// drawn as `+`.
fn half_blocks(view: &RenderedView, w: u16, h: u16, marks: &[([f64; 2], Color)]) -> Vec<Line<'static>> {
    let (iw, ih) = (view.width() as usize, view.height() as usize);
    let rgb = &view.frame.rgb;
    let (w, h) = (w.max(1) as usize, h.max(1) as usize);
    // Square pixels: two image rows per cell row, a cell about twice as tall as wide.
    let cols = w.min(iw);
    let rows = h.min(ih.div_ceil(2)).min(cols.div_ceil(2).max(1));
    let cols = cols.min(rows * 2);
    let px = |x: usize, y: usize| {
        let i = (y.min(ih - 1) * iw + x.min(iw - 1)) * 3;
        Color::Rgb(rgb[i], rgb[i + 1], rgb[i + 2])
    };
    let cell_of = |p: [f64; 2]| {
        (
            (p[0] / iw as f64 * cols as f64).floor() as isize,
            (p[1] / ih as f64 * rows as f64).floor() as isize,
        )
    };
    let marks: Vec<((isize, isize), Color)> = marks.iter().map(|(p, c)| (cell_of(*p), *c)).collect();
    (0..rows)
        .map(|r| {
            let spans: Vec<Span> = (0..cols)
                .map(|c| {
                    let x = c * iw / cols;
                    let top = (2 * r) * ih / (2 * rows);
                    let bottom = (2 * r + 1) * ih / (2 * rows);
                    match marks
                        .iter()
                        .find(|((mc, mr), _)| *mc == c as isize && *mr == r as isize)
                    {
                        Some((_, color)) => Span::styled(
                            "+",
                            Style::default()
                                .fg(*color)
                                .bg(Color::Black)
                                .add_modifier(Modifier::BOLD),
                        ),
                        None => Span::styled("▀", Style::default().fg(px(x, top)).bg(px(x, bottom))),
                    }
                })
                .collect();
            Line::from(spans)
        })
        .collect()
}

fn wrist_block(f: &mut Frame, area: Rect, app: &App, cursor: bool) {
    let block = Block::default().borders(Borders::ALL).title("wrist camera");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let Some(view) = &app.wrist else {
        f.render_widget(Paragraph::new("no scene"), inner);
        return;
    };
    let mut marks = Vec::new();
    if let Some(l) = &app.live {
        let s = l.state();
        if let Some(p) = view.project(s.ground_truth_in_world) {
            marks.push((p, TRUTH));
        }
        if let Some(m) = &s.marked {
            if let Some(p) = view.project(m.pos_in_world) {
                marks.push((p, MARKED));
            }
        }
    }
    if cursor {
        marks.push((app.cursor, CURSOR));
    }
    f.render_widget(
        Paragraph::new(half_blocks(view, inner.width, inner.height, &marks)),
        inner,
    );
}

fn teleop(f: &mut Frame, area: Rect, app: &App) {
    let [image, side] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(area);
    wrist_block(f, image, app, false);
    let Some(l) = &app.live else { return };
    let s = l.state();
    let [info, joints] = Layout::vertical([Constraint::Length(8), Constraint::Min(1)]).areas(side);
    let p = s.ee_pos_in_world;
    let rec = match (s.recording_steps, s.pending_steps) {
        (Some(n), _) => Span::styled(format!("REC {n} steps"), Style::default().fg(Color::Red)),
        (None, Some(n)) => Span::styled(format!("{n} steps: k keep, x drop"), Style::default().fg(Color::Yellow)),
        _ => Span::raw("not recording"),
    };
    let text = vec![
        Line::from(format!(
            "scene {} {}  step {}{}",
            s.scene,
            s.skill,
            s.step,
            if s.success { "  SUCCESS" } else { "" }
        )),
        Line::from(format!("hand ({:+.3}, {:+.3}, {:+.3}) m", p[0], p[1], p[2])),
        Line::from(format!(
            "gripper {:?} {:.1} cm  speed {:.2} m/s  frame {}",
            app.gripper,
            s.gripper_width_m * 100.0,
            app.speed_m_s,
            if app.frame == TeleopFrame::World {
                "world"
            } else {
                "hand"
            }
        )),
        Line::from(format!(
            "drawer {:.1} cm  door {:.2} rad  button {:.1} mm{}",
            s.object.drawer_opening_m * 100.0,
            s.object.door_angle_rad,
            s.object.button_depth_m * 1e3,
            if s.object.led_on { "  LED" } else { "" }
        )),
        Line::from(vec![
            Span::raw("dataset "),
            Span::raw(app.dataset_name.clone()),
            Span::raw("  "),
            rec,
        ]),
    ];
    f.render_widget(
        Paragraph::new(text).block(Block::default().borders(Borders::ALL).title("hand")),
        info,
    );
    let block = Block::default().borders(Borders::ALL).title("joints");
    let inner = block.inner(joints);
    f.render_widget(block, joints);
    for (i, (q, (lo, hi))) in s.joint_pos_rad.iter().zip(&s.joint_limits_rad).enumerate() {
        if i as u16 >= inner.height {
            break;
        }
        let r = Rect {
            y: inner.y + i as u16,
            height: 1,
            ..inner
        };
        let ratio = ((q - lo) / (hi - lo)).clamp(0.0, 1.0);
        let near = ratio < 0.05 || ratio > 0.95;
        f.render_widget(
            Gauge::default()
                .ratio(ratio)
                .label(format!("j{} {:+.2}", i + 1, q))
                .gauge_style(Style::default().fg(if near { Color::Red } else { Color::Blue })),
            r,
        );
    }
}

fn keypoint(f: &mut Frame, area: Rect, app: &App) {
    let [image, side] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(area);
    wrist_block(f, image, app, true);
    let mut text = vec![
        Line::from(format!("cursor pixel ({:.0}, {:.0})", app.cursor[0], app.cursor[1])),
        Line::from(vec![
            Span::styled("+", Style::default().fg(CURSOR)),
            Span::raw(" cursor  "),
            Span::styled("+", Style::default().fg(TRUTH)),
            Span::raw(" ground truth  "),
            Span::styled("+", Style::default().fg(MARKED)),
            Span::raw(" marked"),
        ]),
    ];
    if let (Some(l), Some(v)) = (&app.live, &app.wrist) {
        let s = l.state();
        if let Some(d) = v.back_project(app.cursor) {
            text.push(Line::from(format!(
                "depth point ({:+.3}, {:+.3}, {:+.3}) m",
                d[0], d[1], d[2]
            )));
        }
        match &s.marked {
            Some(m) => {
                let g = s.ground_truth_in_world;
                let e = (0..3).map(|i| (m.pos_in_world[i] - g[i]).powi(2)).sum::<f64>().sqrt();
                text.push(Line::from(format!(
                    "marked ({:+.3}, {:+.3}, {:+.3}) m, {:.1} mm from the ground truth",
                    m.pos_in_world[0],
                    m.pos_in_world[1],
                    m.pos_in_world[2],
                    e * 1e3
                )));
                text.push(Line::from("kept demos and KEY's labels take the marked point"));
            }
            None => text.push(Line::from("nothing marked: enter marks the part under the cursor")),
        }
    }
    f.render_widget(
        Paragraph::new(text)
            .wrap(Wrap { trim: true })
            .block(Block::default().borders(Borders::ALL).title("reference point")),
        side,
    );
}

fn train(f: &mut Frame, area: Rect, app: &App) {
    // 31 columns: the longest shipped name with its mark, "robot-drawer.toml (example)", in its box.
    let [left, right] = Layout::horizontal([Constraint::Length(31), Constraint::Min(20)]).areas(area);
    let items: Vec<ListItem> = app.configs.iter().map(|c| ListItem::new(c.label())).collect();
    let mut state = ListState::default().with_selected(Some(app.config_index));
    let [configs, info] = Layout::vertical([Constraint::Min(3), Constraint::Length(5)]).areas(left);
    f.render_stateful_widget(
        List::new(items)
            .block(Block::default().borders(Borders::ALL).title("configs"))
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED)),
        configs,
        &mut state,
    );
    let job = app.train_job.and_then(|id| app.session.job(id)).map(|j| j.view());
    f.render_widget(
        Paragraph::new(vec![
            Line::from(format!(
                "tiny: {}",
                if app.tiny {
                    "yes (20 episodes)"
                } else {
                    "no (the config's)"
                }
            )),
            Line::from(format!(
                "run: {}",
                app.run_dir()
                    .file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().to_string())
            )),
            Line::from(job.map_or("no job".to_string(), |v| format!("{}: {}", v.status_label(), v.phase))),
        ])
        .wrap(Wrap { trim: true })
        .block(Block::default().borders(Borders::ALL)),
        info,
    );
    let curve = job.map(|v| v.curve.clone()).unwrap_or_default();
    let eval: Vec<(f64, f64)> = curve
        .iter()
        .map(|p| (p.episode as f64, p.success_rate * 100.0))
        .collect();
    let training: Vec<(f64, f64)> = curve
        .iter()
        .filter_map(|p| p.train_success_rate.map(|r| (p.episode as f64, r * 100.0)))
        .collect();
    let max_x = eval.last().map_or(1.0, |p| p.0.max(1.0));
    let datasets = vec![
        Dataset::default()
            .name("evaluated")
            .marker(ratatui::symbols::Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Red))
            .data(&eval),
        Dataset::default()
            .name("training")
            .marker(ratatui::symbols::Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Blue))
            .data(&training),
    ];
    f.render_widget(
        Chart::new(datasets)
            .block(
                Block::default()
                    .borders(Borders::ALL)
                    .title("success (%) by training episode"),
            )
            .x_axis(
                Axis::default()
                    .bounds([0.0, max_x])
                    .labels(vec![Line::from("0"), Line::from(format!("{max_x:.0}"))]),
            )
            .y_axis(Axis::default().bounds([0.0, 100.0]).labels(vec![
                Line::from("0"),
                Line::from("50"),
                Line::from("100"),
            ])),
        right,
    );
}

fn transfer(f: &mut Frame, area: Rect, app: &App) {
    let [settings, table] = Layout::vertical([Constraint::Length(7), Constraint::Min(3)]).areas(area);
    let scene = app.scenes.get(app.scene_index).cloned().unwrap_or_else(|| "A".into());
    let run = app
        .runs
        .get(app.run_index)
        .map_or("no runs".to_string(), |r| match &r.config {
            Ok(c) => format!("{} ({} {})", r.name, c.train.method, c.skill),
            Err(_) => r.name.clone(),
        });
    f.render_widget(
        Paragraph::new(vec![
            Line::from(format!(
                "scene {scene}   desk {} ({:+.2}, {:+.2}) m",
                app.level, app.desk_offset_m[0], app.desk_offset_m[1]
            )),
            Line::from(format!("policy: {}", app.policy.label())),
            Line::from(format!("run: {run}")),
            Line::from(format!(
                "trials: {}   skill of the GMM: datasets/{}",
                app.trials, app.dataset_name
            )),
        ])
        .block(Block::default().borders(Borders::ALL).title("evaluation")),
        settings,
    );
    let rows: Vec<Row> = app
        .evals
        .iter()
        .filter_map(|e| app.session.job(e.job).map(|j| (e, j.view())))
        .map(|(e, v)| {
            let t = v.trials;
            let (rate, ci) = if t.done > 0 {
                let [lo, hi] = wilson_interval(t.successes, t.done);
                (
                    format!("{:.0}%", t.successes as f64 / t.done as f64 * 100.0),
                    format!("{:.0}-{:.0}%", lo * 100.0, hi * 100.0),
                )
            } else {
                ("-".into(), "-".into())
            };
            Row::new(vec![
                Cell::from(e.scene.clone()),
                Cell::from(e.desk.clone()),
                Cell::from(e.policy.clone()),
                Cell::from(format!("{}/{}", t.successes, t.done.max(t.total))),
                Cell::from(rate),
                Cell::from(ci),
                Cell::from(v.status_label()).style(status_style(v)),
            ])
        })
        .collect();
    f.render_widget(
        Table::new(
            rows,
            // At 80 columns: the policy's label whole ("GMM at the truth"), 200/200 trials,
            // 100-100%, cancelled.
            [
                Constraint::Length(6),
                Constraint::Length(21),
                Constraint::Min(16),
                Constraint::Length(7),
                Constraint::Length(4),
                Constraint::Length(8),
                Constraint::Length(9),
            ],
        )
        .header(
            Row::new(vec!["scene", "desk", "policy", "ok/n", "rate", "95% CI", "status"])
                .style(Style::default().add_modifier(Modifier::BOLD)),
        )
        .block(Block::default().borders(Borders::ALL).title("results")),
        table,
    );
}

fn datasets(f: &mut Frame, area: Rect, app: &App) {
    let [list, detail] = Layout::horizontal([Constraint::Percentage(45), Constraint::Percentage(55)]).areas(area);
    let items: Vec<ListItem> = app
        .datasets
        .iter()
        .map(|e| {
            ListItem::new(match &e.summary {
                Ok(s) => format!("{} ({} demos)", e.name, s.demos),
                Err(_) => format!("{} (unreadable)", e.name),
            })
        })
        .collect();
    let mut state = ListState::default().with_selected((!app.datasets.is_empty()).then_some(app.dataset_index));
    f.render_stateful_widget(
        List::new(items)
            .block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(format!("datasets ({})", app.datasets.len())),
            )
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED)),
        list,
        &mut state,
    );
    let mut text = Vec::new();
    if let Some(e) = app.datasets.get(app.dataset_index) {
        match &e.summary {
            Ok(s) => {
                text.push(Line::from(format!(
                    "{}: {} in scene {}",
                    e.name, s.info.skill, s.info.scene
                )));
                text.push(Line::from(format!(
                    "{} demos, {} Hz, robot {}",
                    s.demos, s.info.control_hz, s.info.robot
                )));
                text.push(Line::from(format!(
                    "images: {}",
                    s.info
                        .camera
                        .map_or("none".into(), |c| format!("{}x{}", c.width, c.height))
                )));
                if let Some(last) = s.files.last() {
                    text.push(Line::from(format!("d trashes the last demo, {last}")));
                }
            }
            Err(m) => text.push(Line::from(Span::styled(m.clone(), Style::default().fg(Color::Red)))),
        }
    }
    match &app.check {
        Some(Ok(m)) => text.push(Line::from(Span::styled(m.clone(), Style::default().fg(Color::Green)))),
        Some(Err(m)) => text.push(Line::from(Span::styled(
            format!("invalid: {m}"),
            Style::default().fg(Color::Red),
        ))),
        None => text.push(Line::from("v validates every demo")),
    }
    f.render_widget(
        Paragraph::new(text)
            .wrap(Wrap { trim: true })
            .block(Block::default().borders(Borders::ALL).title("dataset")),
        detail,
    );
}

fn robot(f: &mut Frame, area: Rect, app: &App) {
    let [left, right] = Layout::horizontal([Constraint::Percentage(40), Constraint::Percentage(60)]).areas(area);
    // The job's box holds its title, status, a two-line prompt, progress, the hand under
    // keyboard teleop with the jog keys, and the tally.
    let [list, job] = Layout::vertical([Constraint::Min(3), Constraint::Length(13)]).areas(left);
    let items: Vec<ListItem> = app
        .robot_configs
        .iter()
        // The file's name (the full path overflows a narrow terminal).
        .map(|c| ListItem::new(c.label()))
        .collect();
    let mut state = ListState::default().with_selected((!app.robot_configs.is_empty()).then_some(app.robot_index));
    f.render_stateful_widget(
        List::new(items)
            .block(Block::default().borders(Borders::ALL).title("robot configs"))
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED)),
        list,
        &mut state,
    );
    let name = app.robot_dataset_name();
    let mut text = vec![Line::from(format!("{}: datasets/{name}", app.skill))];
    match app.robot_view() {
        Some(v) => {
            text.push(Line::from(Span::styled(
                format!("job {} {}", v.id, v.status_label()),
                status_style(v),
            )));
            text.push(Line::from(Span::styled(
                v.phase.clone(),
                Style::default().fg(Color::Yellow).add_modifier(Modifier::BOLD),
            )));
            if let Some((done, total, unit)) = v.progress {
                text.push(Line::from(format!("{done}/{total} {}", unit.name())));
            }
            if let Some((p, recording)) = v.robot_hand {
                let rec = recording.map_or_else(String::new, |n| format!(", recording {n} steps"));
                text.push(Line::from(format!(
                    "hand ({:.3}, {:.3}, {:.3}) m{rec}",
                    p[0], p[1], p[2]
                )));
            }
            if app.robot_teleop && !v.status.is_over() {
                text.push(Line::from(format!(
                    "jog {:.3} m/s, gripper {:?}",
                    app.speed_m_s, app.robot_gripper
                )));
                text.push(Line::from("arrows x/y, PgUp/PgDn z,"));
                text.push(Line::from("space stops, o gripper, +/- speed"));
            }
            if v.trials.done > 0 {
                // A training job's tally is its current evaluation's; its training episodes
                // are judged too but show in the curve (F4).
                let what = if v.kind == JobKind::Train { "evaluation: " } else { "" };
                text.push(Line::from(format!(
                    "{what}{} of {} judged episodes succeeded",
                    v.trials.successes, v.trials.done
                )));
            }
        }
        None => text.push(Line::from(
            "g records demos by hand-guiding, k by keyboard teleop (up/down pick a robot), v evaluates the skill",
        )),
    }
    f.render_widget(
        Paragraph::new(text)
            .wrap(Wrap { trim: true })
            .block(Block::default().borders(Borders::ALL).title("robot job")),
        job,
    );
    let height = right.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = app.robot_view().map_or_else(Vec::new, |v| {
        let skip = v.log.len().saturating_sub(height);
        v.log.iter().skip(skip).map(|l| Line::from(l.clone())).collect()
    });
    f.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::default().borders(Borders::ALL).title("on the robot")),
        right,
    );
}
