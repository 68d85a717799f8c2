//! Writes the procedural meshes the project ships in `assets/` (made here, from nothing
//! third-party), deterministically: `cargo run --release --bin make-assets`.
//! `tests/assets.rs` checks that the committed files equal what this program makes.
//!
//! - `assets/demo-blob.obj`: an icosphere (level 4, 2,562 vertices) stretched into an elongated
//!   body with smooth bumps: the default input of the README's main command until the data
//!   issue's procedural quadruped template replaces it.

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    std::fs::create_dir_all(&dir).expect("assets/");
    let text = spectralflow::mesh::shapes::demo_blob_obj();
    spectralflow::util::write::write_atomic(&dir.join("demo-blob.obj"), |w| w.write_all(text.as_bytes())).expect("write assets/demo-blob.obj");
    println!("wrote {}", dir.join("demo-blob.obj").display());
}
