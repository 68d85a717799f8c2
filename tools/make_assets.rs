//! Writes the procedural meshes the project ships in `assets/` (made here, from nothing
//! third-party), deterministically: `cargo run --release --bin make-assets`.
//! `tests/assets.rs` checks that the committed files equal what this program makes.
//!
//! - `assets/template-quadruped.obj`: the reference template (`src/mesh/template.rs`): a
//!   procedural quadruped, +Y up, facing +Z, 4700 vertices; the spectral frame every shape is
//!   aligned to and the default input of the README's main command.
//! - `assets/template-alignment.safetensors` (only when the ULRSSM weights are found through
//!   `SPECTRALFLOW_MODELS`, default `../shared/models`): the template's alignment to itself as
//!   `animate` computes it (`T`, `S`, the shape feature `f`, the orientation) with the shipped
//!   model's alignment recipe (`assets/denoiser.safetensors`), so `animate` on the template
//!   needs no network. `tests/animate.rs` checks it against a fresh alignment.
//! - `assets/template-side.safetensors` (likewise): the template's descriptor side under the
//!   ULRSSM network (its 128 feature eigenpairs and descriptors, `align::stored_side`), which
//!   `build_template` reads instead of recomputing. `tests/align.rs` checks it against a fresh
//!   side, bit for bit.

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    std::fs::create_dir_all(&dir).expect("assets/");
    let path = dir.join("template-quadruped.obj");
    let text = spectralflow::mesh::template::quadruped_obj();
    spectralflow::util::write::write_atomic(&path, |w| w.write_all(text.as_bytes()))
        .expect("write assets/template-quadruped.obj");
    println!("wrote {}", path.display());

    let models = spectralflow::cli::align::models_dir().join("ulrssm/smal.pth");
    if !models.exists() {
        println!(
            "skipped assets/template-alignment.safetensors: {} is not there",
            models.display()
        );
        return;
    }
    let (_, mesh) = spectralflow::Mesh::load(&path, &Default::default()).expect("template");
    let cache = template_alignment(&mesh);
    let out = dir.join("template-alignment.safetensors");
    cache
        .save(&out)
        .expect("write assets/template-alignment.safetensors");
    println!(
        "wrote {} (condition number {:.3})",
        out.display(),
        cache.condition_number
    );
    let out = dir.join("template-side.safetensors");
    template_side(&out);
    println!("wrote {}", out.display());
}

/// The template's descriptor side under the ULRSSM network, as `build_template` computes it.
fn template_side(out: &Path) {
    use spectralflow::align::{stored_side, AlignOptions, Descriptor, DescriptorSide};
    let descriptor = spectralflow::cli::align::descriptor_from_arg(None).expect("ULRSSM");
    let Descriptor::Network(net) = &descriptor else {
        unreachable!("the default descriptor is the network")
    };
    let mesh = spectralflow::mesh::template::quadruped_mesh();
    let opts = AlignOptions::default();
    let side = DescriptorSide::new(&mesh, &descriptor, &opts, "template").expect("template side");
    let fp = spectralflow::data::dataset::fingerprint(&mesh);
    stored_side::save(out, &side, &fp, &net.fingerprint)
        .expect("write assets/template-side.safetensors");
}

/// The template aligned to itself exactly as `spectralflow animate` aligns an input for the
/// shipped model.
fn template_alignment(mesh: &spectralflow::Mesh) -> spectralflow::align::cache::CachedAlignment {
    use spectralflow::align::{AlignOptions, Template};
    use spectralflow::data::dataset::{fingerprint, prepare, BuildOptions};
    let descriptor = spectralflow::cli::align::descriptor_from_arg(None).expect("ULRSSM");
    let model = spectralflow::pipeline::load_model(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors"),
    )
    .expect("the shipped model");
    let mut opts = BuildOptions {
        align: AlignOptions {
            k: 32,
            ..Default::default()
        },
        ..Default::default()
    };
    model.alignment.apply(&mut opts.align);
    let template = Template::build(
        spectralflow::mesh::template::quadruped_mesh(),
        &descriptor,
        &opts.align,
    )
    .expect("template");
    let prep = prepare(mesh, &template, &descriptor, &opts).expect("alignment");
    spectralflow::align::cache::CachedAlignment::of(
        &prep.alignment,
        &fingerprint(mesh),
        "ulrssm:smal.pth",
        model.alignment,
    )
}
