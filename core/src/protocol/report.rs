//! The protocol's products: one JSON file per evaluated cell, the run's manifest, and the
//! tables and refine-vs-scratch curves built from the cells and the jobs' curves.
use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::data::fsio::read_json_if_exists;
use crate::data::write_bytes_atomic;
use crate::env::DisplacementLevel;
use crate::error::{Error, Result};
use crate::job::{CurvePoint, SkillPreparation};
use crate::math::mean_std;
use crate::math::wilson_interval;
use crate::protocol::config::Model;
use crate::protocol::plan::{self, JobKind, Stage};
use crate::protocol::runner::Protocol;
use crate::report::{
    BarSeries, Bars, Chart, Guide, HeatMap, Line, Series, font_available, mean_over_seeds, write_chart,
};
use crate::skill::SkillKind;

/// One evaluated cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub skill: SkillKind,
    pub seed: u64,
    pub model: Model,
    pub scene: String,
    pub displacement: DisplacementLevel,
    pub trials: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    /// KEY's mean 3-D error on the frames with the point in view (measured against the
    /// ground truth the target env withheld from the agent).
    pub key_error_m: Option<f64>,
    pub key_presence_accuracy: Option<f64>,
    /// The error of the running average that grounded the skill.
    #[serde(default)]
    pub key_anchor_error_m: Option<f64>,
    pub eval_secs: f64,
}

/// Timings and facts of a run, beside its results.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Manifest {
    pub experiment: String,
    pub quick: bool,
    /// The checkout's commit when the run started (`-dirty` with changes), and the commit the
    /// binary was built from: where they differ, the binary ran older or newer code.
    pub git_commit: String,
    #[serde(default)]
    pub binary_commit: String,
    pub machine: String,
    pub seeds: Vec<u64>,
    pub eval_seed: u64,
    /// Wall seconds of every stage run (not of skipped ones), by stage id.
    pub stage_secs: BTreeMap<String, f64>,
    /// Wall seconds of the last run, and summed over runs.
    pub last_run_secs: f64,
    pub total_secs: f64,
    pub runs: usize,
    /// Where the run's skills and training jobs live (`kisgmm report` reads their curves).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub work_dir: Option<std::path::PathBuf>,
}

impl Manifest {
    /// The manifest at `path`, or a new one where there is none yet; an unreadable or
    /// malformed one is an error (never silently replaced).
    pub fn load_or_default(path: &Path) -> Result<Manifest> {
        Ok(read_json_if_exists(path)?.unwrap_or_default())
    }
}

impl Protocol {
    /// A training job's config as it ran (saved beside its run), else as the experiment makes
    /// it: a report reads the results folder alone, from any folder, even where the source
    /// configs the experiment named are not (they resolve against the folder it ran from).
    fn ran_job_config(&self, skill: SkillKind, seed: u64, kind: &JobKind) -> Result<Option<crate::job::JobConfig>> {
        let saved = self.job_dir(skill, seed, kind).config_path();
        if saved.exists() {
            return Ok(Some(crate::job::JobConfig::load(&saved)?));
        }
        self.job_config(skill, seed, kind)
    }

    /// The finished cells on disk.
    pub fn cells(&self) -> Result<Vec<CellResult>> {
        let mut out = Vec::new();
        for stage in plan::plan(&self.cfg) {
            if let Stage::Cell(c) = stage {
                out.extend(read_json_if_exists::<CellResult>(&self.cell_path(&c))?);
            }
        }
        Ok(out)
    }

    /// `table.md` and `table.csv`: per skill, models by rows, scene (and displacement) by
    /// columns, the mean success over seeds with its standard deviation.
    pub fn write_tables(&self) -> Result<()> {
        let cells = self.cells()?;
        let columns: Vec<(String, DisplacementLevel)> = self
            .cfg
            .scenes
            .iter()
            .flat_map(|s| self.cfg.displacements.iter().map(move |d| (s.clone(), *d)))
            .collect();
        let column_label = |(s, d): &(String, DisplacementLevel)| {
            if *d == DisplacementLevel::None {
                s.clone()
            } else {
                format!("{s} {d}")
            }
        };
        let mut md = format!("# {}\n\n{}\n\n", self.cfg.name, self.cfg.description.trim());
        md.push_str(&format!(
            "Success rate in % (mean ± standard deviation over seeds {:?}; {} trials per cell).\n",
            self.cfg.seeds, self.cfg.trials
        ));
        let mut csv = String::from("skill,model,scene,displacement,mean,std,seeds,values\n");
        for skill in &self.cfg.skills {
            md.push_str(&format!("\n## {skill}\n\n| model |"));
            for c in &columns {
                md.push_str(&format!(" {} |", column_label(c)));
            }
            md.push_str("\n|---|");
            md.push_str(&"---|".repeat(columns.len()));
            md.push('\n');
            for &model in &self.cfg.models {
                md.push_str(&format!("| {} |", model.label()));
                for (scene, d) in &columns {
                    let values: Vec<f64> = cells
                        .iter()
                        .filter(|c| c.skill == *skill && c.model == model && &c.scene == scene && c.displacement == *d)
                        .map(|c| c.success_rate)
                        .collect();
                    let (mean, std) = mean_std(&values);
                    if values.is_empty() {
                        md.push_str(" - |");
                    } else {
                        md.push_str(&format!(" {:.0} ± {:.0} |", mean * 100.0, std * 100.0));
                    }
                    csv.push_str(&format!(
                        "{skill},{},{scene},{d},{mean:.4},{std:.4},{},{}\n",
                        model.name(),
                        values.len(),
                        values.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(";")
                    ));
                }
                md.push('\n');
            }
        }
        if self.cfg.random_layouts.is_some() {
            md.push_str(&self.write_generalisation(&cells)?);
        }
        if font_available() {
            for chart_set in self.table_charts(&cells, &columns) {
                let (skill, bars, heat) = chart_set;
                bars.write(&self.out, &format!("table-{skill}-bars"))?;
                heat.write(&self.out, &format!("table-{skill}-heat"))?;
            }
        }
        write_bytes_atomic(&self.out.join("table.md"), md.as_bytes())?;
        write_bytes_atomic(&self.out.join("table.csv"), csv.as_bytes())
    }

    /// Tables 1-2 as figures, per skill: a grouped bar chart (scenes or displacement levels as
    /// groups, models by colour, the mean over seeds with the 95% Wilson interval of all their
    /// trials as whiskers) and a heat map of the mean success (models by rows).
    pub fn table_charts(
        &self,
        cells: &[CellResult],
        columns: &[(String, DisplacementLevel)],
    ) -> Vec<(SkillKind, Chart, Chart)> {
        let label = |(s, d): &(String, DisplacementLevel)| {
            if *d == DisplacementLevel::None {
                s.clone()
            } else {
                format!("{s} {d}")
            }
        };
        let groups: Vec<String> = columns.iter().map(label).collect();
        let mut out = Vec::new();
        for &skill in &self.cfg.skills {
            let mut series = Vec::new();
            let mut heat = Vec::new();
            for &model in &self.cfg.models {
                let values: Vec<Option<(f64, f64, f64)>> = columns
                    .iter()
                    .map(|(scene, d)| {
                        let of: Vec<&CellResult> = cells
                            .iter()
                            .filter(|c| {
                                c.skill == skill && c.model == model && &c.scene == scene && c.displacement == *d
                            })
                            .collect();
                        if of.is_empty() {
                            return None;
                        }
                        let mean = of.iter().map(|c| c.success_rate).sum::<f64>() / of.len() as f64;
                        let trials: usize = of.iter().map(|c| c.trials).sum();
                        let successes: f64 = of.iter().map(|c| c.success_rate * c.trials as f64).sum();
                        let [lo, hi] = wilson_interval(successes.round() as usize, trials);
                        Some((mean * 100.0, lo * 100.0, hi * 100.0))
                    })
                    .collect();
                heat.push(values.iter().map(|v| v.map(|v| v.0)).collect());
                series.push(BarSeries {
                    name: model.label().into(),
                    color: model.color(),
                    values,
                });
            }
            let what = if columns.iter().any(|c| c.1 != DisplacementLevel::None) {
                "scene and displacement"
            } else {
                "scene"
            };
            let bars = Chart::success_bars(
                &format!("{}: {skill}", self.cfg.name),
                what,
                Bars {
                    groups: groups.clone(),
                    series,
                },
            );
            let map = Chart::success_heat(
                &format!("{}: {skill}, success (%)", self.cfg.name),
                HeatMap {
                    rows: self.cfg.models.iter().map(|m| m.label().to_string()).collect(),
                    columns: groups.clone(),
                    values: heat,
                },
            );
            out.push((skill, bars, map));
        }
        out
    }

    /// Rebuilds every table and figure of the results folder from its cells and its jobs'
    /// curves (nothing is run), and writes `report.md` showing them in order.
    pub fn write_report(&self) -> Result<std::path::PathBuf> {
        self.write_tables()?;
        self.write_curves()?;
        let mut md = format!(
            "# Report: {}

",
            self.cfg.name
        );
        let read = |f: &str| {
            let path = self.out.join(f);
            std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))
        };
        let table = read("table.md")?;
        md.push_str(
            "## Tables

",
        );
        md.push_str(table.trim_start_matches(|c| c != '\n').trim_start());
        md.push('\n');
        let exists = |f: &str| self.out.join(f).exists();
        for &skill in &self.cfg.skills {
            let figures: Vec<String> = [
                format!("table-{skill}-bars.png"),
                format!("table-{skill}-heat.png"),
                format!("curves-{skill}-episodes.png"),
                format!("curves-{skill}-time.png"),
                format!("generalisation-{skill}-worst.png"),
            ]
            .into_iter()
            .filter(|f| exists(f))
            .collect();
            if figures.is_empty() {
                continue;
            }
            md.push_str(&format!("\n## Figures: {skill}\n\n"));
            for f in figures {
                md.push_str(&format!("![{f}]({f})\n\n"));
            }
        }
        if exists("curves.md") {
            md.push_str("\n## Episodes to 90%\n\n");
            let curves = read("curves.md")?;
            md.push_str(curves.trim_start_matches(|c| c != '\n').trim_start());
            md.push('\n');
        }
        let path = self.out.join("report.md");
        write_bytes_atomic(&path, md.as_bytes())?;
        Ok(path)
    }

    /// The random layouts' summary (`generalisation.md`, `generalisation.csv`, returned as
    /// markdown too): per skill and model (and displacement level), the success in each layout
    /// as the mean over seeds, then the mean and standard deviation over layouts and the worst
    /// layout; and the refinement curves of KIS-GMM in the five layouts where it did worst
    /// zero-shot (`generalisation-<skill>-worst.png` / `.svg`).
    fn write_generalisation(&self, cells: &[CellResult]) -> Result<String> {
        let Some(random) = &self.cfg.random_layouts else {
            return Ok(String::new());
        };
        let layouts = random.scene_names();
        let mut md = format!(
            "\n## Random layouts\n\n{} layouts (layout seeds {:?}); success in % per layout as the \
             mean over seeds {:?}, then the mean ± standard deviation over layouts and the worst \
             layout.\n",
            layouts.len(),
            random.seeds,
            self.cfg.seeds
        );
        let mut csv = String::from("skill,model,displacement,layouts,mean,std,worst_layout,worst\n");
        for &skill in &self.cfg.skills {
            md.push_str(&format!(
                "\n### {skill}\n\n| model | displacement | layouts | mean ± std | worst |\n|---|---|---|---|---|\n"
            ));
            let mut zero_shot: Vec<(f64, String)> = Vec::new();
            let mut refined: Vec<(String, f64)> = Vec::new();
            for &model in &self.cfg.models {
                for &d in &self.cfg.displacements {
                    let per_layout: Vec<(String, f64)> = layouts
                        .iter()
                        .filter_map(|l| {
                            let v: Vec<f64> = cells
                                .iter()
                                .filter(|c| {
                                    c.skill == skill && c.model == model && &c.scene == l && c.displacement == d
                                })
                                .map(|c| c.success_rate)
                                .collect();
                            (!v.is_empty()).then(|| (l.clone(), mean_std(&v).0))
                        })
                        .collect();
                    if per_layout.is_empty() {
                        continue;
                    }
                    let values: Vec<f64> = per_layout.iter().map(|(_, v)| *v).collect();
                    let (mean, std) = mean_std(&values);
                    let worst = per_layout
                        .iter()
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .cloned()
                        .unwrap_or_default();
                    if model == Model::KisGmmZeroShot && d == DisplacementLevel::None {
                        zero_shot = per_layout.iter().map(|(l, v)| (*v, l.clone())).collect();
                    }
                    if model == Model::KisGmmRefined && d == DisplacementLevel::None {
                        refined = per_layout.clone();
                    }
                    md.push_str(&format!(
                        "| {} | {d} | {} | {:.0} ± {:.0} | {:.0} ({}) |\n",
                        model.label(),
                        per_layout.len(),
                        mean * 100.0,
                        std * 100.0,
                        worst.1 * 100.0,
                        worst.0
                    ));
                    csv.push_str(&format!(
                        "{skill},{},{d},{},{mean:.4},{std:.4},{},{:.4}\n",
                        model.name(),
                        per_layout.len(),
                        worst.0,
                        worst.1
                    ));
                }
            }
            // The refinement curves where zero-shot transfer did worst.
            zero_shot.sort_by(|a, b| a.0.total_cmp(&b.0));
            if !zero_shot.is_empty() {
                // Named here, so that `[target.scenes]` can refine in just these.
                let listed: Vec<String> = zero_shot
                    .iter()
                    .take(5)
                    .map(|(v, l)| match refined.iter().find(|(r, _)| r == l) {
                        Some((_, r)) => format!("{l} {:.0}% (refined {:.0}%)", v * 100.0, r * 100.0),
                        None => format!("{l} {:.0}%", v * 100.0),
                    })
                    .collect();
                md.push_str(&format!(
                    "\nKIS-GMM zero-shot's five worst layouts: {}.\n",
                    listed.join(", ")
                ));
            }
            // Each worst layout's refinement curves, read once: (layout, [(seed, curve)]).
            let mut worst_curves = Vec::new();
            for (_, layout) in zero_shot.iter().take(5) {
                let mut curves = Vec::new();
                for &seed in &self.cfg.seeds {
                    let curve = self
                        .job_dir(skill, seed, &JobKind::Refine(layout.clone()))
                        .read_curve()?;
                    if !curve.is_empty() {
                        curves.push((seed, curve));
                    }
                }
                worst_curves.push((layout.clone(), curves));
            }
            let series: Vec<Series> = worst_curves
                .iter()
                .flat_map(|(layout, curves)| {
                    curves.iter().map(move |(seed, curve)| Series {
                        name: format!("{layout}, seed {seed}"),
                        points: curve.iter().map(|p| (p.episode as f64, p.success_rate)).collect(),
                    })
                })
                .collect();
            if !series.is_empty() && font_available() {
                // Per layout: each seed a thin line, their mean with its 95% interval (one
                // seed: its own interval).
                let mut lines = Vec::new();
                for (i, (layout, curves)) in worst_curves.iter().enumerate() {
                    let color = LAYOUT_COLOURS[i % LAYOUT_COLOURS.len()];
                    match curves.as_slice() {
                        [] => {}
                        [(_, one)] => lines.push(crate::job::evaluated_line(layout.clone(), color, 3, one)),
                        many => {
                            let points: Vec<Vec<(f64, f64)>> = many
                                .iter()
                                .map(|(_, c)| c.iter().map(|p| (p.episode as f64, p.success_rate * 100.0)).collect())
                                .collect();
                            let trials = self.cfg.target.eval_trials * many.len();
                            lines.extend(seeds_and_their_mean(layout, color, &points, Some(trials)));
                        }
                    }
                }
                Chart::success_lines(
                    &format!("{skill}: refinement in the five layouts worst zero-shot"),
                    "target episodes",
                    lines,
                    Vec::new(),
                )
                .write(&self.out, &format!("generalisation-{skill}-worst"))?;
                md.push_str(&format!(
                    "\nRefinement in the five layouts worst zero-shot: `generalisation-{skill}-worst.png`.\n"
                ));
            } else if !series.is_empty() {
                write_chart(
                    &self.out,
                    &format!("generalisation-{skill}-worst"),
                    &format!("{skill}: refinement in the five layouts worst zero-shot"),
                    "target episodes",
                    "success rate",
                    &series,
                )?;
                md.push_str(&format!(
                    "\nRefinement in the five layouts worst zero-shot: `generalisation-{skill}-worst.png`.\n"
                ));
            }
        }
        write_bytes_atomic(&self.out.join("generalisation.md"), md.as_bytes())?;
        write_bytes_atomic(&self.out.join("generalisation.csv"), csv.as_bytes())?;
        Ok(md)
    }

    /// The learning curves of target refinement and of learning from scratch (Figure 2):
    /// success against episodes and against wall time, per skill, as PNG, SVG and CSV, plus
    /// the episodes each needed to first reach 90%.
    ///
    /// Learning from scratch spends episodes in the scene before it trains (its demos, the
    /// rollouts that choose its GMM, its encoder's rollouts); the curves put its points after
    /// them, and the table gives both counts. Its points from before its KEY detector is
    /// accurate (the source's rule for a best checkpoint) are left out: there the skill
    /// rides on its demos' reference point, which in its own scene is the ground truth.
    pub fn write_curves(&self) -> Result<()> {
        if self.cfg.curves.is_empty() {
            return Ok(());
        }
        let mut csv = String::from("skill,seed,scene,run,episode,episodes_in_scene,wall_secs,success_rate,key_ready\n");
        let mut md = String::from(
            "# Refinement vs learning from scratch\n\n\
             First evaluated episode at >= 90% success (none: never). Learning from scratch \
             counts its training episodes, then every episode it spent in the scene: its \
             demos, the rollouts choosing its GMM and its encoder's rollouts come first. \
             Its points before its KEY detector is accurate do not count (the skill is then \
             grounded at its demos' reference point, its own scene's ground truth).\n\n\
             | skill | seed | scene | refine | scratch | scratch, all episodes in the scene |\n|---|---|---|---|---|---|\n",
        );
        for &skill in &self.cfg.skills {
            let (mut by_episode, mut by_time) = (Vec::new(), Vec::new());
            let mut figure: Vec<SeedCurve> = Vec::new();
            for &seed in &self.cfg.seeds {
                for scene in &self.cfg.curves {
                    let mut reached = Vec::new();
                    for (run, kind) in [
                        ("refine", JobKind::Refine(scene.clone())),
                        ("scratch", JobKind::Scratch(scene.clone())),
                    ] {
                        let dir = self.job_dir(skill, seed, &kind);
                        let scratch = matches!(kind, JobKind::Scratch(_));
                        let prep = if scratch { SkillPreparation::load(&dir)? } else { None };
                        let (lead_episodes, lead_secs) = if scratch {
                            let encoder = self
                                .ran_job_config(skill, seed, &kind)?
                                .map_or(0, |c| c.train.episodes_before_training());
                            (
                                prep.map_or(0, |p| p.episodes) + encoder,
                                prep.map_or(0.0, |p| p.wall_secs),
                            )
                        } else {
                            (0, 0.0)
                        };
                        let curve = dir.read_curve()?;
                        for p in &curve {
                            csv.push_str(&format!(
                                "{skill},{seed},{scene},{run},{},{},{:.2},{:.4},{}\n",
                                p.episode,
                                p.episode + lead_episodes,
                                p.wall_secs + lead_secs,
                                p.success_rate,
                                p.key_ready
                            ));
                        }
                        let (counted, pending): (Vec<&CurvePoint>, Vec<&CurvePoint>) =
                            curve.iter().partition(|p| p.key_ready);
                        let first = counted.iter().find(|p| p.success_rate >= 0.9);
                        reached.push(first.map_or("none".to_string(), |p| p.episode.to_string()));
                        if scratch {
                            let all = first.map_or("none".to_string(), |p| (p.episode + lead_episodes).to_string());
                            reached.push(if prep.is_none() {
                                format!("{all} (demos and fit selection not recorded)")
                            } else {
                                all
                            });
                        }
                        let name = format!("{run} in {scene}, seed {seed}");
                        let trials = self
                            .ran_job_config(skill, seed, &kind)?
                            .map_or(0, |c| c.train.eval_trials);
                        figure.push(SeedCurve {
                            run,
                            scene: scene.clone(),
                            trials,
                            by_episode: counted
                                .iter()
                                .map(|p| ((p.episode + lead_episodes) as f64, p.success_rate * 100.0, p.ci95))
                                .collect(),
                            by_time: counted
                                .iter()
                                .map(|p| (p.wall_secs + lead_secs, p.success_rate * 100.0, p.ci95))
                                .collect(),
                            pending_by_episode: pending
                                .iter()
                                .map(|p| ((p.episode + lead_episodes) as f64, p.success_rate * 100.0))
                                .collect(),
                            pending_by_time: pending
                                .iter()
                                .map(|p| (p.wall_secs + lead_secs, p.success_rate * 100.0))
                                .collect(),
                        });
                        by_episode.push(Series {
                            name: name.clone(),
                            points: counted
                                .iter()
                                .map(|p| ((p.episode + lead_episodes) as f64, p.success_rate))
                                .collect(),
                        });
                        by_time.push(Series {
                            name,
                            points: counted
                                .iter()
                                .map(|p| (p.wall_secs + lead_secs, p.success_rate))
                                .collect(),
                        });
                    }
                    md.push_str(&format!(
                        "| {skill} | {seed} | {scene} | {} | {} | {} |\n",
                        reached[0], reached[1], reached[2]
                    ));
                }
            }
            let title = format!("{skill}: target refinement vs learning from scratch");
            if font_available() {
                figure_two(&title, "episodes in the scene", &figure, |c| {
                    (&c.by_episode, &c.pending_by_episode)
                })
                .write(&self.out, &format!("curves-{skill}-episodes"))?;
                figure_two(&title, "wall time in the scene (s)", &figure, |c| {
                    (&c.by_time, &c.pending_by_time)
                })
                .write(&self.out, &format!("curves-{skill}-time"))?;
                continue;
            }
            write_chart(
                &self.out,
                &format!("curves-{skill}-episodes"),
                &title,
                "episodes in the scene",
                "success rate",
                &by_episode,
            )?;
            write_chart(
                &self.out,
                &format!("curves-{skill}-time"),
                &title,
                "wall time in the scene (s)",
                "success rate",
                &by_time,
            )?;
        }
        write_bytes_atomic(&self.out.join("curves.csv"), csv.as_bytes())?;
        write_bytes_atomic(&self.out.join("curves.md"), md.as_bytes())
    }
}

/// Success curves (in %) of several seeds: each seed a thin line out of the legend, then
/// their mean as a thick line, its band the 95% Wilson interval of the seeds' trials pooled
/// at each point (`pooled_trials`: their sum), or the seeds' range where the trials are not
/// known.
fn seeds_and_their_mean(
    label: &str,
    color: crate::report::Rgb,
    seeds: &[Vec<(f64, f64)>],
    pooled_trials: Option<usize>,
) -> Vec<Line> {
    let mut lines: Vec<Line> = seeds
        .iter()
        .map(|seed| {
            let mut thin = Line::new(String::new(), color, 1, seed.clone());
            thin.in_legend = false;
            thin
        })
        .collect();
    let mean = mean_over_seeds(seeds);
    let (legend, band): (String, Vec<(f64, f64, f64)>) = match pooled_trials {
        Some(n) => (
            format!("{label}, mean of {} seeds (95% interval)", seeds.len()),
            mean.iter()
                .map(|m| {
                    let k = (m.1 / 100.0 * n as f64).round() as usize;
                    let ci = wilson_interval(k.min(n), n);
                    (m.0, ci[0] * 100.0, ci[1] * 100.0)
                })
                .collect(),
        ),
        None => (
            format!("{label}, mean of {} seeds (range)", seeds.len()),
            mean.iter().map(|m| (m.0, m.2, m.3)).collect(),
        ),
    };
    let mut line = Line::new(legend, color, 3, mean.iter().map(|m| (m.0, m.1)).collect());
    line.band = Some(band);
    lines.push(line);
    lines
}

/// The five worst layouts' colours in the generalisation figure: none of them a model's
/// (`Model::color`), so a layout is not read as a model.
const LAYOUT_COLOURS: [crate::report::Rgb; 5] = [[0, 0, 0], [0, 128, 128], [128, 128, 0], [0, 0, 128], [199, 21, 133]];

/// One seed's learning curve of one run kind in one scene: (x, success %, 95% interval).
#[derive(Clone)]
struct SeedCurve {
    run: &'static str,
    scene: String,
    /// Evaluation trials per point (0 where the job's config is not there to say).
    trials: usize,
    by_episode: Vec<(f64, f64, [f64; 2])>,
    by_time: Vec<(f64, f64, [f64; 2])>,
    /// Points evaluated before the run's KEY detector was accurate (learning from scratch
    /// early on): shown dashed, not counted.
    pending_by_episode: Vec<(f64, f64)>,
    pending_by_time: Vec<(f64, f64)>,
}

/// One axis of a seed's curve: the counted points (x, success %, 95% interval as fractions)
/// and the points shown but not counted (x, success %).
type CurveAxis<'a> = (&'a Vec<(f64, f64, [f64; 2])>, &'a Vec<(f64, f64)>);

/// Figure 2 as the paper draws it: per run kind (refinement, learning from scratch) and
/// scene, the mean over seeds as a thick line with its 95% Wilson interval as the band (the
/// seeds' trials at a point pooled; one seed: its own interval), each seed as a thin line,
/// and the 90% line. Where a seed's trial count is unknown the band is the seeds' range.
fn figure_two(title: &str, x_label: &str, curves: &[SeedCurve], pick: impl Fn(&SeedCurve) -> CurveAxis<'_>) -> Chart {
    let mut keys: Vec<(&'static str, String)> = Vec::new();
    for c in curves {
        if !keys.iter().any(|k| k.0 == c.run && k.1 == c.scene) {
            keys.push((c.run, c.scene.clone()));
        }
    }
    let mut lines = Vec::new();
    for (run, scene) in keys {
        let color = if run == "scratch" {
            Model::Scratch.color()
        } else {
            Model::KisGmmRefined.color()
        };
        let label = if run == "scratch" {
            "learning from scratch"
        } else {
            "KIS-GMM refinement"
        };
        let pending: Vec<&Vec<(f64, f64)>> = curves
            .iter()
            .filter(|c| c.run == run && c.scene == scene)
            .map(|c| pick(c).1)
            .filter(|c| !c.is_empty())
            .collect();
        for (i, seed) in pending.iter().enumerate() {
            let mut dashed = Line::new(
                format!("{label} in {scene} before its KEY is accurate (not counted)"),
                color,
                1,
                seed.to_vec(),
            );
            dashed.dashed = true;
            dashed.in_legend = i == 0;
            lines.push(dashed);
        }
        let picked: Vec<(&Vec<(f64, f64, [f64; 2])>, usize)> = curves
            .iter()
            .filter(|c| c.run == run && c.scene == scene)
            .map(|c| (pick(c).0, c.trials))
            .filter(|c| !c.0.is_empty())
            .collect();
        let seeds: Vec<&Vec<(f64, f64, [f64; 2])>> = picked.iter().map(|c| c.0).collect();
        // Every seed's trials known: the mean's interval pools them (k of N at each point).
        let pooled_trials = picked
            .iter()
            .all(|c| c.1 > 0)
            .then(|| picked.iter().map(|c| c.1).sum::<usize>());
        match seeds.as_slice() {
            [] => {}
            [one] => {
                let mut line = Line::new(
                    format!("{label} in {scene} (95% interval)"),
                    color,
                    3,
                    one.iter().map(|p| (p.0, p.1)).collect(),
                );
                line.band = Some(one.iter().map(|p| (p.0, p.2[0] * 100.0, p.2[1] * 100.0)).collect());
                lines.push(line);
            }
            many => {
                let points: Vec<Vec<(f64, f64)>> =
                    many.iter().map(|c| c.iter().map(|p| (p.0, p.1)).collect()).collect();
                lines.extend(seeds_and_their_mean(
                    &format!("{label} in {scene}"),
                    color,
                    &points,
                    pooled_trials,
                ));
            }
        }
    }
    Chart::success_lines(
        title,
        x_label,
        lines,
        vec![Guide {
            y: 90.0,
            label: "90%".into(),
        }],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::ChartKind;

    fn seed(run: &'static str, points: &[(f64, f64)], pending: &[(f64, f64)]) -> SeedCurve {
        let counted: Vec<(f64, f64, [f64; 2])> = points.iter().map(|&(x, y)| (x, y, [0.25, 0.75])).collect();
        SeedCurve {
            run,
            scene: "B".into(),
            trials: 50,
            by_episode: counted.clone(),
            by_time: counted,
            pending_by_episode: pending.to_vec(),
            pending_by_time: pending.to_vec(),
        }
    }

    /// Figure 2's data: per seed a thin line, the mean over seeds with the 95% interval of
    /// the seeds' pooled trials as its band (the seeds' range where their trials are not
    /// known), one seed alone with its Wilson band, the points before KEY is accurate dashed
    /// and out of the mean, the 90% guide, the 0-100% axis, the models' colours.
    #[test]
    fn figure_two_draws_the_mean_over_seeds_with_its_95_percent_interval() {
        let curves = vec![
            seed("refine", &[(0.0, 60.0), (50.0, 90.0)], &[]),
            seed("refine", &[(0.0, 80.0), (50.0, 100.0)], &[]),
            seed("scratch", &[(700.0, 50.0)], &[(600.0, 0.0), (650.0, 10.0)]),
        ];
        let chart = figure_two("t", "episodes", &curves, |c| (&c.by_episode, &c.pending_by_episode));
        assert_eq!(chart.y_range, (0.0, 100.0));
        assert_eq!(chart.x_range, (0.0, 700.0));
        let ChartKind::Lines { lines, guides } = &chart.kind else {
            panic!("a line chart");
        };
        assert_eq!(guides.iter().map(|g| g.y).collect::<Vec<_>>(), vec![90.0]);
        let refine: Vec<&Line> = lines
            .iter()
            .filter(|l| l.color == Model::KisGmmRefined.color())
            .collect();
        assert_eq!(refine.len(), 3, "two seeds and their mean");
        let mean = refine.iter().find(|l| l.in_legend).unwrap();
        assert_eq!(mean.points, vec![(0.0, 70.0), (50.0, 95.0)]);
        // Two seeds of 50 trials: 70 and 95 of 100.
        let pooled = |k| {
            let ci = wilson_interval(k, 100);
            (ci[0] * 100.0, ci[1] * 100.0)
        };
        let band: Vec<(f64, f64)> = mean.band.as_ref().unwrap().iter().map(|b| (b.1, b.2)).collect();
        assert_eq!(band, vec![pooled(70), pooled(95)]);
        assert!(band[0].0 > 60.0 && band[0].0 < 70.0 && band[1].1 < 100.0, "{band:?}");
        assert!(mean.name.contains("95% interval"), "{}", mean.name);
        // Seeds whose trials are unknown keep the range.
        let mut unknown = curves.clone();
        unknown.iter_mut().for_each(|c| c.trials = 0);
        let chart = figure_two("t", "episodes", &unknown, |c| (&c.by_episode, &c.pending_by_episode));
        let ChartKind::Lines { lines, .. } = &chart.kind else {
            panic!("a line chart");
        };
        let mean = lines
            .iter()
            .find(|l| l.color == Model::KisGmmRefined.color() && l.in_legend)
            .unwrap();
        assert_eq!(
            mean.band.as_deref(),
            Some(&[(0.0, 60.0, 80.0), (50.0, 90.0, 100.0)][..])
        );
        assert!(mean.name.contains("(range)"), "{}", mean.name);
        assert!(refine.iter().filter(|l| !l.in_legend).all(|l| l.width == 1));
        let scratch: Vec<&Line> = lines.iter().filter(|l| l.color == Model::Scratch.color()).collect();
        let dashed = scratch.iter().find(|l| l.dashed).unwrap();
        assert_eq!(dashed.points, vec![(600.0, 0.0), (650.0, 10.0)]);
        assert!(dashed.band.is_none());
        let alone = scratch.iter().find(|l| !l.dashed).unwrap();
        assert_eq!(alone.points, vec![(700.0, 50.0)]);
        assert_eq!(alone.band.as_deref(), Some(&[(700.0, 25.0, 75.0)][..]));
    }
}
