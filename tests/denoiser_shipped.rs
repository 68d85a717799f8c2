//! The trained model in `assets/`: what it says about itself is true — its architecture, its
//! template, its training record — and, with the shared data, it is really trained on them.

mod common;

use std::path::Path;

use spectralflow::align::features::ulrssm::UlrssmNet;
use spectralflow::align::{AlignOptions, Descriptor, Template};
use spectralflow::data::actions::Vocabulary;
use spectralflow::data::dataset::{build, fingerprint, BuildOptions};
use spectralflow::denoiser::diffusion::Schedule;
use spectralflow::denoiser::train::{fixed_protocol_loss, TrainingSet};
use spectralflow::denoiser::{Layout, LossWeights, Model};
use spectralflow::mesh::{template, Mesh, WeldOptions};

fn shipped() -> Model {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors");
    Model::load(&p).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn shipped_model_is_the_documented_architecture_on_the_builtin_template() {
    let m = shipped();
    let c = m.config();
    let expected = spectralflow::cli::train::default_config(
        32,
        25,
        Vocabulary::default().labels.len(),
        c.feature_dim,
    );
    assert_eq!(
        *c, expected,
        "the shipped model is not the default architecture"
    );
    assert_eq!(m.labels, Vocabulary::default().labels);
    let (v, f) = template::quadruped(0.04);
    let tmesh = Mesh::from_triangles(v, f, &WeldOptions::default())
        .unwrap()
        .1;
    assert_eq!(
        m.template_fingerprint,
        fingerprint(&tmesh),
        "trained against another template"
    );
    assert_eq!(m.schedule.steps(), 1000);
    // The training record the docs chart (`assets/denoiser-training.csv`) matches the one inside the model.
    let csv = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser-training.csv"),
    )
    .unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
    let col = |name: &str| -> f64 {
        last[header.iter().position(|h| *h == name).unwrap()]
            .parse()
            .unwrap()
    };
    assert_eq!(col("step") as u64, m.training["steps"].as_u64().unwrap());
    let recorded = m.training["final_heldout_loss"].as_f64().unwrap();
    assert!(
        (col("heldout_loss") - recorded).abs() <= 1e-6 * (1.0 + recorded),
        "CSV {} vs model {recorded}",
        col("heldout_loss")
    );
}

/// Against the shared data (rebuilt here, without augmentation): the shipped weights have a
/// fraction of an untrained model's loss on the training species' windows, and less than it on
/// the held-out species'. (The shipped model predicts x₀: an untrained one outputs about 0, the
/// trivial predictor, whose loss is the windows' mean square — 1 on the training windows by
/// the normalization, 2.3 on the held-out Wolf's larger motions. A trained x₀ model keeps a large
/// share of it at high noise levels, where x₀ cannot be known, so the bar is lower than an ε
/// model's.)
#[test]
fn shipped_model_is_trained_on_the_shared_data() {
    let (Some(data), Some(models)) = (common::shared_data(), common::shared_models()) else {
        return;
    };
    let m = shipped();
    let net = UlrssmNet::open(&models.join("ulrssm/smal.pth")).unwrap();
    let descriptor = Descriptor::Network(Box::new(net));
    let (v, f) = template::quadruped(0.04);
    // Built with the alignment the model records for its training data.
    let mut opts = BuildOptions {
        holdout: vec!["wolf".into()],
        ..Default::default()
    };
    m.alignment.apply(&mut opts.align);
    let tpl = Template::build(
        Mesh::from_triangles(v, f, &WeldOptions::default())
            .unwrap()
            .1,
        &descriptor,
        &AlignOptions::default(),
    )
    .unwrap();
    let sources = [
        data.join("quaternius-animals"),
        data.join("gltf-fox"),
        data.join("sumner-horse-gallop"),
    ];
    let ds = build(
        &sources,
        &tpl,
        &descriptor,
        &Vocabulary::default(),
        &opts,
        &mut |_, _| {},
    )
    .unwrap();
    let dir = common::temp_dir("shipped");
    let path = dir.join("ds.safetensors");
    ds.save(&path).unwrap();
    let set = TrainingSet::open(&path).unwrap();
    assert!(!set.heldout.is_empty());
    let untrained = Layout::new(m.config()).init(1);
    let (sched, lw) = (Schedule::ddpm(), LossWeights::default());
    for (name, windows, bar) in [
        ("training species", &set.train, 0.75),
        ("held-out species", &set.heldout, 1.0),
    ] {
        let trained =
            fixed_protocol_loss(&m.layout, &m.params, &m.norm, &sched, &lw, &set, windows, 2)
                .diffusion;
        let init = fixed_protocol_loss(
            &m.layout, &untrained, &m.norm, &sched, &lw, &set, windows, 2,
        )
        .diffusion;
        eprintln!(
            "{name}: diffusion loss {trained:.4} (untrained {init:.4}) on {} windows",
            windows.len()
        );
        assert!(
            trained < bar * init,
            "{name}: {trained} is not below {bar} × the untrained {init}"
        );
    }
}
