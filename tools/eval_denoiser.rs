//! Table 2 of the paper for trained models: diffusion loss, vertex error of generated motion
//! against the ground truth of the same action and first frame, smoothness — on the data set's
//! held-out windows (or its training windows), with references (no motion; another clip of the
//! same action). See `src/denoiser/eval.rs` for the definitions.
//!
//! `cargo run --release --bin eval-denoiser -- --dataset DATA.safetensors --model A.safetensors
//! [--model B.safetensors ...] [--steps 50] [--eta 1] [--guidance 1] [--split heldout|train]
//! [--max-windows N] [--seed S] [--by-timestep] [--json]`
//!
//! `--by-timestep`: no sampling; per diffusion timestep the model's x₀ error against the zero and
//! `√ᾱ·x_t` predictors and how much its prediction moves with the noise draw
//! ([`loss_by_timestep`]).

use std::path::PathBuf;

use spectralflow::denoiser::eval::{evaluate, loss_by_timestep};
use spectralflow::denoiser::train::TrainingSet;
use spectralflow::denoiser::{Model, Sampler};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let all = |name: &str| -> Vec<String> {
        args.iter()
            .enumerate()
            .filter(|(_, a)| *a == name)
            .filter_map(|(i, _)| args.get(i + 1).cloned())
            .collect()
    };
    let one = |name: &str| all(name).into_iter().next();
    let fail = |m: String| -> ! {
        eprintln!("eval-denoiser: {m}");
        std::process::exit(2)
    };
    let dataset = PathBuf::from(
        one("--dataset").unwrap_or_else(|| fail("--dataset FILE is required".into())),
    );
    let models = all("--model");
    if models.is_empty() {
        fail("at least one --model FILE is required".into());
    }
    let steps: usize = one("--steps").and_then(|s| s.parse().ok()).unwrap_or(50);
    let guidance: f64 = one("--guidance")
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let seed: u64 = one("--seed").and_then(|s| s.parse().ok()).unwrap_or(0);
    let eta: f64 = one("--eta").and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let json = args.iter().any(|a| a == "--json");
    let set = TrainingSet::open(&dataset).unwrap_or_else(|e| fail(e.to_string()));
    let split = one("--split").unwrap_or_else(|| "heldout".into());
    let mut windows = match split.as_str() {
        "heldout" => set.heldout.clone(),
        "train" => set.train.clone(),
        s => fail(format!("--split {s}: expected heldout or train")),
    };
    if let Some(m) = one("--max-windows").and_then(|s| s.parse::<usize>().ok()) {
        let stride = windows.len().div_ceil(m.max(1)).max(1);
        windows = windows.into_iter().step_by(stride).collect();
    }
    if args.iter().any(|a| a == "--by-timestep") {
        // Where along the diffusion each model's x̂₀ is good (no sampling).
        let ts = [
            5usize, 20, 50, 100, 200, 300, 400, 500, 600, 700, 800, 900, 999,
        ];
        let mut all_rows = Vec::new();
        for m in &models {
            let model =
                Model::load(std::path::Path::new(m)).unwrap_or_else(|e| fail(e.to_string()));
            let rows = loss_by_timestep(&model, &set, &windows, &ts, seed);
            if !json {
                println!("{m}: x0 error by timestep on {} {split} windows (normalized units; frame 0 left out)", windows.len());
                println!("| t | ᾱ | model | zero | √ᾱ·x_t | noise sensitivity | prediction RMS |");
                println!("|---|---|---|---|---|---|---|");
                for r in &rows {
                    println!(
                        "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |",
                        r.t,
                        r.alpha_bar,
                        r.model,
                        r.zero,
                        r.linear,
                        r.noise_sensitivity,
                        r.prediction_rms
                    );
                }
            }
            all_rows.push(serde_json::json!({"model": m, "by_timestep": rows}));
        }
        if json {
            println!(
                "{}",
                serde_json::json!({"dataset": dataset, "split": split, "windows": windows.len(), "models": all_rows})
            );
        }
        return;
    }
    let mut rows = Vec::new();
    if !json {
        println!(
            "{} {split} windows of {}; DDIM {steps} steps, η {eta}, guidance {guidance}",
            windows.len(),
            dataset.display()
        );
        println!("| model | diffusion loss | vertex error | smoothness (generated / truth) | vertex error, no motion | vertex error, another clip of the action | seconds |");
        println!("|---|---|---|---|---|---|---|");
    }
    for m in &models {
        let model = Model::load(std::path::Path::new(m)).unwrap_or_else(|e| fail(e.to_string()));
        let r = evaluate(
            &model,
            &set,
            &windows,
            Sampler::Ddim { steps, eta },
            guidance,
            seed,
            &mut |_| {},
        )
        .unwrap_or_else(|e| fail(format!("{m}: {e}")));
        if !json {
            println!(
                "| {m} | {:.4} | {:.4} | {:.2e} / {:.2e} | {:.4} | {} | {:.0} |",
                r.diffusion_loss,
                r.vertex_error,
                r.smoothness,
                r.smoothness_truth,
                r.vertex_error_static,
                r.vertex_error_other_clip
                    .map_or("–".into(), |v| format!("{v:.4}")),
                r.seconds
            );
        }
        rows.push(serde_json::json!({"model": m, "metrics": r}));
    }
    if json {
        println!(
            "{}",
            serde_json::json!({"dataset": dataset.display().to_string(), "split": split, "steps": steps, "eta": eta, "guidance": guidance, "results": rows})
        );
    }
}
