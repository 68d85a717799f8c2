//! Writes the procedural meshes the project ships in `assets/` (made here, from nothing
//! third-party), deterministically: `cargo run --release --bin make-assets`.
//! `tests/assets.rs` checks that the committed files equal what this program makes.
//!
//! - `assets/template-quadruped.obj`: the reference template (`src/mesh/template.rs`): a
//!   procedural quadruped, +Y up, facing +Z, 4700 vertices; the spectral frame every shape is
//!   aligned to and the default input of the README's main command.

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    std::fs::create_dir_all(&dir).expect("assets/");
    let path = dir.join("template-quadruped.obj");
    let text = spectralflow::mesh::template::quadruped_obj();
    spectralflow::util::write::write_atomic(&path, |w| w.write_all(text.as_bytes())).expect("write assets/template-quadruped.obj");
    println!("wrote {}", path.display());
}
