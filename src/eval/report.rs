//! The markdown page of `spectralflow eval --report DIR`: the tables of [`Evaluation`] beside
//! the real data's ceilings, the confusion matrices, and PNG plots — recognition per action,
//! the denoiser's and the recognizer's training curves, and the paper's Fig. 8 analogue (a 2D
//! PCA of one action's `ΔC` trajectories across species, in each species' own eigenbasis and
//! in the aligned one).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use faer::Side;

use super::plot::{write_png, BarChart, LineChart, ScatterChart, Series};
use super::recognizer::Recognizer;
use super::{Evaluation, Measures};

/// One species' trajectory of an action: `(identity, aligned ΔC_t, own-basis ΔC_t)`.
pub type SpeciesTrajectory = (String, Vec<Vec<f64>>, Vec<Vec<f64>>);

/// Per action, its trajectories across species: `(identity, aligned ΔC_t, own-basis ΔC_t)`,
/// each a list of frames of `k·3` numbers; `plotted` names the action drawn.
pub struct Fig8 {
    pub plotted: String,
    pub per_action: Vec<(String, Vec<SpeciesTrajectory>)>,
}

/// What the report is made of.
pub struct ReportInputs<'a> {
    pub evaluation: &'a Evaluation,
    pub model: &'a Path,
    pub recognizer: &'a Recognizer,
    pub recognizer_path: &'a Path,
    pub dataset: &'a Path,
    pub split: String,
    /// The denoiser's training CSV (`spectralflow train --log`), when found.
    pub denoiser_log: Option<&'a str>,
    pub fig8: Option<Fig8>,
    pub command: String,
}

fn f(x: Option<f64>) -> String {
    match x {
        None => "–".into(),
        Some(0.0) => "0".into(),
        Some(v) if v.abs() >= 100.0 => format!("{v:.0}"),
        Some(v) if v.abs() >= 0.01 => format!("{v:.3}"),
        Some(v) => format!("{v:.2e}"),
    }
}

fn pct(x: Option<f64>) -> String {
    x.map_or("–".into(), |v| format!("{:.0}%", 100.0 * v))
}

/// The overall rows: measure, generated, real (every window of the split), real (the samples'
/// mixture, [`Measures::matched`]).
fn overall_rows(m: &Measures) -> Vec<(&'static str, String, String, String)> {
    let c = &m.matched;
    let no = || "–".to_string();
    vec![
        (
            "recognition accuracy ↑",
            pct(m.recognition_accuracy),
            pct(m.gt_recognition_accuracy),
            pct(c.gt_recognition_accuracy),
        ),
        (
            "nearest-clip check ↑",
            pct(m.nearest_clip_accuracy),
            pct(m.gt_nearest_clip_accuracy),
            pct(c.gt_nearest_clip_accuracy),
        ),
        (
            "nearest-clip check: other bodies' real motion",
            no(),
            no(),
            pct(c.transfer_nearest_clip_accuracy),
        ),
        (
            "FID ↓ (real: one half against the other)",
            f(m.fid),
            f(m.gt_fid),
            no(),
        ),
        (
            "FID ↓, real weighted to the samples' actions",
            f(c.fid),
            no(),
            f(c.gt_fid),
        ),
        ("diversity → real", f(m.diversity), f(m.gt_diversity), no()),
        (
            "multimodality → real",
            f(m.multimodality),
            f(m.gt_multimodality),
            no(),
        ),
        (
            "vertex error, best of N ↓ (real: no motion)",
            f(m.vertex_error.best),
            f(m.vertex_error.no_motion),
            no(),
        ),
        (
            "vertex error, mean of N ↓",
            f(m.vertex_error.mean),
            no(),
            no(),
        ),
        (
            "first-frame offset as drawn ↓ (before anchoring)",
            f(m.first_frame_offset),
            "0".into(),
            no(),
        ),
        (
            "smoothness: velocity term",
            f(m.smoothness.velocity),
            f(m.gt_smoothness.velocity),
            no(),
        ),
        (
            "smoothness: acceleration term",
            f(m.smoothness.acceleration),
            f(m.gt_smoothness.acceleration),
            no(),
        ),
        (
            "ARAP against frame 0",
            f(m.arap),
            f(m.gt_arap),
            f(c.gt_arap),
        ),
        (
            "RMSE against frame 0 (rigidly aligned)",
            f(m.rmse),
            f(m.gt_rmse),
            f(c.gt_rmse),
        ),
    ]
}

/// A plain-text table of the overall and per-action measures, for the terminal.
pub fn summary_table(ev: &Evaluation) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<48} {:>10} {:>10} {:>10}",
        "overall", "generated", "real", "real, mix"
    );
    for (name, g, r, c) in overall_rows(&ev.overall) {
        let _ = writeln!(s, "{name:<48} {g:>10} {r:>10} {c:>10}");
    }
    let _ = writeln!(
        s,
        "\n{:<8} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>7} {:>7} {:>7} {:>7}",
        "action",
        "windows",
        "samples",
        "recog",
        "real",
        "FID",
        "real FID",
        "VE",
        "static",
        "ARAP",
        "RMSE"
    );
    for (a, m) in &ev.per_action {
        let _ = writeln!(
            s,
            "{:<8} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>7} {:>7} {:>7} {:>7}",
            a,
            m.windows,
            m.samples,
            pct(m.recognition_accuracy),
            pct(m.gt_recognition_accuracy),
            f(m.fid),
            f(m.gt_fid),
            f(m.vertex_error.best),
            f(m.vertex_error.no_motion),
            f(m.arap),
            f(m.rmse)
        );
    }
    s
}

/// The two leading principal directions of a point set (rows) and its mean.
pub fn pca2(points: &[Vec<f64>]) -> (Vec<f64>, [Vec<f64>; 2]) {
    let d = points.first().map_or(0, Vec::len);
    let (mu, cov) = super::metrics::gaussian(points);
    if d < 2 {
        return (mu, [vec![1.0; d], vec![0.0; d]]);
    }
    let eig = cov
        .self_adjoint_eigen(Side::Lower)
        .expect("symmetric eigen");
    let u = eig.U();
    let col = |j: usize| -> Vec<f64> {
        let mut v: Vec<f64> = (0..d).map(|i| u[(i, j)]).collect();
        // Sign: the largest entry positive (a deterministic picture).
        let big = v
            .iter()
            .cloned()
            .fold(0.0f64, |a, b| if b.abs() > a.abs() { b } else { a });
        if big < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
        v
    };
    (mu, [col(d - 1), col(d - 2)])
}

/// Cross-species spread of same-action trajectories: the mean over species pairs of the mean
/// per-frame distance between their `ΔC_t`, divided by the mean per-frame norm of `ΔC_t`. 0 when
/// every species moves alike in coefficient space; the alignment is meant to lower it.
pub fn spread(trajectories: &[&Vec<Vec<f64>>]) -> Option<f64> {
    let dist = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let (mut pair, mut np) = (0.0, 0usize);
    for i in 0..trajectories.len() {
        for j in i + 1..trajectories.len() {
            let (a, b) = (trajectories[i], trajectories[j]);
            let n = a.len().min(b.len());
            pair += (0..n).map(|t| dist(&a[t], &b[t])).sum::<f64>() / n.max(1) as f64;
            np += 1;
        }
    }
    let frames: Vec<&Vec<f64>> = trajectories.iter().flat_map(|t| t.iter()).collect();
    let norm = frames
        .iter()
        .map(|v| v.iter().map(|x| x * x).sum::<f64>().sqrt())
        .sum::<f64>()
        / frames.len().max(1) as f64;
    (np > 0 && norm > 0.0).then(|| pair / np as f64 / norm)
}

/// Phase-free agreement of same-action motion across species: the mean over species pairs of
/// the cosine between their second-moment matrices `S = Σ_t ΔC_t ΔC_tᵀ` (Frobenius inner
/// product). 1 when two species excite the same coefficients with the same signs and
/// correlations, whatever their timing; it drops when eigenvectors swap, flip or mix.
pub fn agreement(trajectories: &[&Vec<Vec<f64>>]) -> Option<f64> {
    let moments: Vec<Vec<f64>> = trajectories
        .iter()
        .map(|t| {
            let d = t.first().map_or(0, Vec::len);
            let mut m = vec![0.0; d * d];
            for v in t.iter() {
                for a in 0..d {
                    for b in 0..d {
                        m[a * d + b] += v[a] * v[b];
                    }
                }
            }
            m
        })
        .collect();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let (mut acc, mut n) = (0.0, 0usize);
    for i in 0..moments.len() {
        for j in i + 1..moments.len() {
            let den = (dot(&moments[i], &moments[i]) * dot(&moments[j], &moments[j])).sqrt();
            if den > 0.0 {
                acc += dot(&moments[i], &moments[j]) / den;
                n += 1;
            }
        }
    }
    (n > 0).then(|| acc / n as f64)
}

fn scatter_of(title: &str, species: &[(String, &Vec<Vec<f64>>)]) -> ScatterChart {
    let all: Vec<Vec<f64>> = species
        .iter()
        .flat_map(|(_, t)| t.iter().cloned())
        .collect();
    let (mu, [p1, p2]) = pca2(&all);
    let proj = |v: &[f64], p: &[f64]| {
        v.iter()
            .zip(&mu)
            .zip(p)
            .map(|((x, m), q)| (x - m) * q)
            .sum::<f64>()
    };
    let groups = species
        .iter()
        .map(|(name, t)| Series {
            label: name.clone(),
            points: t.iter().map(|v| (proj(v, &p1), proj(v, &p2))).collect(),
        })
        .collect();
    ScatterChart {
        title: title.into(),
        x_label: "PC 1".into(),
        y_label: "PC 2".into(),
        groups,
        connect: true,
    }
}

/// Writes `DIR/report.md` and its PNGs; returns the markdown's path.
pub fn write_report(dir: &Path, r: &ReportInputs) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let ev = r.evaluation;
    let mut md = String::new();
    let _ = writeln!(md, "# spectralflow evaluation\n");
    let _ = writeln!(md, "`{}`\n", r.command);
    let _ = writeln!(
        md,
        "- model: `{}`; recognizer: `{}` ({} parameters)",
        r.model.display(),
        r.recognizer_path.display(),
        r.recognizer.params.len()
    );
    let _ = writeln!(
        md,
        "- data set: `{}`, split `{}`: {} real windows of {} identities ({}); ARAP/RMSE on {}",
        r.dataset.display(),
        r.split,
        ev.overall.windows,
        ev.identities.len(),
        ev.identities.join(", "),
        if ev.mesh_identities.is_empty() {
            "none".to_string()
        } else {
            ev.mesh_identities.join(", ")
        }
    );
    let o = &ev.options;
    let _ = writeln!(md, "- {} samples per evaluated window, up to {} windows per (identity, action), sampler {:?}, guidance {}, seed {}; {} generated motions in {:.0} s\n", o.samples, o.windows_per_pair, o.sampler, o.guidance, o.seed, ev.overall.samples, ev.seconds);
    let _ = writeln!(md, "Definitions: `src/eval/metrics.rs` and `src/eval/mod.rs`. Recognition, FID, diversity and multimodality are measured on the recognizer's features; the *real* columns are the same measure on real windows (FID: one half of them against the other), i.e. the ceiling. Vertex errors are area-weighted RMS vertex distances in template units (the template fits the unit sphere), against the window each sample started from; *no motion* is ΔĈ = 0.\n");
    let _ = writeln!(md, "## Overall\n\n*Real* is every real window of the split, in its own mixture of actions; *real, samples' mix* is the {} windows the samples started from (FID: every real window, weighted so that each action carries the samples' share of it) — the like-for-like reference.\n", ev.overall.matched.windows);
    let _ = writeln!(
        md,
        "| measure | generated | real | real, samples' mix |\n|---|---|---|---|"
    );
    for (name, g, rr, c) in overall_rows(&ev.overall) {
        let _ = writeln!(md, "| {name} | {g} | {rr} | {c} |");
    }
    let _ = writeln!(md, "\n## Per action\n\n| action | real windows | samples | recognition | real recognition | FID | real FID | multimodality | real MM | VE best | VE mean | no motion | ARAP | real ARAP | RMSE | real RMSE |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (a, m) in &ev.per_action {
        let _ = writeln!(
            md,
            "| {a} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            m.windows,
            m.samples,
            pct(m.recognition_accuracy),
            pct(m.gt_recognition_accuracy),
            f(m.fid),
            f(m.gt_fid),
            f(m.multimodality),
            f(m.gt_multimodality),
            f(m.vertex_error.best),
            f(m.vertex_error.mean),
            f(m.vertex_error.no_motion),
            f(m.arap),
            f(m.gt_arap),
            f(m.rmse),
            f(m.gt_rmse)
        );
    }
    // Recognition bars.
    let cats: Vec<String> = ev.per_action.keys().cloned().collect();
    let bars = BarChart {
        title: "Recognition accuracy per action".into(),
        y_label: "accuracy".into(),
        categories: cats.clone(),
        series: vec![
            (
                "generated".into(),
                ev.per_action
                    .values()
                    .map(|m| m.recognition_accuracy.unwrap_or(0.0))
                    .collect(),
            ),
            (
                "real".into(),
                ev.per_action
                    .values()
                    .map(|m| m.gt_recognition_accuracy.unwrap_or(0.0))
                    .collect(),
            ),
        ],
        y_max: Some(1.0),
    };
    write_png(&dir.join("recognition.png"), &bars.render(900, 420))?;
    let _ = writeln!(md, "\n![recognition per action](recognition.png)\n");
    // Confusion matrices over the actions present.
    let present: Vec<usize> = (0..ev.labels.len())
        .filter(|&a| ev.per_action.contains_key(&ev.labels[a]))
        .collect();
    for (title, cm) in [("generated", &ev.confusion), ("real", &ev.gt_confusion)] {
        let _ = writeln!(
            md,
            "### Confusion, {title} (rows: true action, columns: recognized)\n"
        );
        let _ = writeln!(
            md,
            "| | {} | other |\n|---|{}---|",
            present
                .iter()
                .map(|&a| ev.labels[a].as_str())
                .collect::<Vec<_>>()
                .join(" | "),
            "---|".repeat(present.len())
        );
        for &a in &present {
            let other: usize = (0..ev.labels.len())
                .filter(|b| !present.contains(b))
                .map(|b| cm[a][b])
                .sum();
            let _ = writeln!(
                md,
                "| **{}** | {} | {other} |",
                ev.labels[a],
                present
                    .iter()
                    .map(|&b| cm[a][b].to_string())
                    .collect::<Vec<_>>()
                    .join(" | ")
            );
        }
        md.push('\n');
    }
    // Training curves.
    let _ = writeln!(md, "## Training\n");
    if let Some(csv) = r.denoiser_log {
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let rows: Vec<Vec<f64>> = lines
            .map(|l| {
                l.split(',')
                    .map(|x| x.trim().parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        let col = |name: &str| header.iter().position(|h| *h == name);
        if let Some(step) = col("step") {
            let series: Vec<Series> = ["loss", "train_eval_loss", "heldout_loss"]
                .iter()
                .filter_map(|n| {
                    col(n).map(|c| Series {
                        label: n.to_string(),
                        points: rows
                            .iter()
                            .filter(|r| r.len() > c.max(step))
                            .map(|r| (r[step], r[c]))
                            .collect(),
                    })
                })
                .collect();
            let chart = LineChart {
                title: "Denoiser training (Eq. 10 loss)".into(),
                x_label: "step".into(),
                y_label: "loss".into(),
                series,
                log_y: true,
            };
            write_png(&dir.join("training-denoiser.png"), &chart.render(900, 420))?;
            let _ = writeln!(md, "![denoiser training](training-denoiser.png)\n");
        }
    }
    if let Some(log) = r.recognizer.training["log"].as_array() {
        let get = |k: &str| -> Vec<(f64, f64)> {
            log.iter()
                .filter_map(|row| Some((row["step"].as_f64()?, row[k].as_f64()?)))
                .collect()
        };
        let chart = LineChart {
            title: "Recognizer training".into(),
            x_label: "step".into(),
            y_label: "accuracy".into(),
            series: vec![
                Series {
                    label: "train accuracy (augmented, balanced)".into(),
                    points: get("train_accuracy"),
                },
                Series {
                    label: "held-out accuracy".into(),
                    points: get("heldout_accuracy"),
                },
            ],
            log_y: false,
        };
        write_png(
            &dir.join("training-recognizer.png"),
            &chart.render(900, 420),
        )?;
        let _ = writeln!(md, "![recognizer training](training-recognizer.png)\n");
    }
    // Fig. 8.
    if let Some(fig) = &r.fig8 {
        let _ = writeln!(
            md,
            "## Fig. 8 analogue: one action across species, before and after alignment\n"
        );
        let _ = writeln!(md, "One window per species (base identities, training and held-out), `ΔC_t = C_t − C_0` per frame in each species' own eigenbasis (signs, order and rotations of the eigenvectors as each mesh's eigensolver gave them; the frames decoded from the aligned reconstruction and projected, `φᵀM V_t`) and in the aligned basis. *Agreement* (phase-free): the mean over species pairs of the cosine between their second-moment matrices `Σ_t ΔC_t ΔC_tᵀ` — 1 when two species excite the same coefficients with the same signs and correlations, whatever their timing, which is what the alignment is for; also without coefficient 0 (the constant eigenvector: the whole body's translation). *Spread* (phase-sensitive): the mean over species pairs of the mean per-frame distance between their trajectories over the mean per-frame norm (√2 ≈ 1.41 for unrelated trajectories of equal size; clips of one action from different rigs differ in timing, so it stays near that either way).\n");
        let _ = writeln!(md, "| action | species | agreement, own bases | agreement, aligned | without translation, own | without translation, aligned | spread, own bases | spread, aligned |\n|---|---|---|---|---|---|---|---|");
        for (action, species) in &fig.per_action {
            if species.len() < 2 {
                continue;
            }
            let sr = spread(&species.iter().map(|x| &x.2).collect::<Vec<_>>());
            let sa = spread(&species.iter().map(|x| &x.1).collect::<Vec<_>>());
            let gr = agreement(&species.iter().map(|x| &x.2).collect::<Vec<_>>());
            let ga = agreement(&species.iter().map(|x| &x.1).collect::<Vec<_>>());
            // Without coefficient 0 (its three entries): the constant eigenvector, i.e. the
            // translation of the whole body.
            let drop0 = |t: &Vec<Vec<f64>>| -> Vec<Vec<f64>> {
                t.iter().map(|v| v[3..].to_vec()).collect()
            };
            let (r0, a0): (Vec<_>, Vec<_>) =
                species.iter().map(|x| (drop0(&x.2), drop0(&x.1))).unzip();
            let (gr0, ga0) = (
                agreement(&r0.iter().collect::<Vec<_>>()),
                agreement(&a0.iter().collect::<Vec<_>>()),
            );
            let _ = writeln!(
                md,
                "| {action} | {} | {} | {} | {} | {} | {} | {} |",
                species.len(),
                f(gr),
                f(ga),
                f(gr0),
                f(ga0),
                f(sr),
                f(sa)
            );
        }
        if let Some((_, species)) = fig.per_action.iter().find(|(a, _)| *a == fig.plotted) {
            let aligned: Vec<(String, &Vec<Vec<f64>>)> =
                species.iter().map(|(n, a, _)| (n.clone(), a)).collect();
            let raw: Vec<(String, &Vec<Vec<f64>>)> =
                species.iter().map(|(n, _, r)| (n.clone(), r)).collect();
            write_png(
                &dir.join("fig8-before-alignment.png"),
                &scatter_of(&format!("{}: own eigenbases", fig.plotted), &raw).render(700, 560),
            )?;
            write_png(
                &dir.join("fig8-after-alignment.png"),
                &scatter_of(&format!("{}: aligned basis", fig.plotted), &aligned).render(700, 560),
            )?;
            let _ = writeln!(md, "\n`{}` across {} species, each set projected on its own two leading principal components:\n", fig.plotted, species.len());
            let _ = writeln!(md, "| own eigenbases | aligned |\n|---|---|\n| ![before](fig8-before-alignment.png) | ![after](fig8-after-alignment.png) |\n");
        }
    }
    let path = dir.join("report.md");
    crate::util::write::write_atomic(&path, |w| w.write_all(md.as_bytes()))?;
    Ok(path)
}
