//! What the project ships in `assets/`, compiled into the binary: the trained denoiser, the
//! action recognizer, the demo template and its stored alignment. The files stay the source of
//! truth (`tests/assets.rs` checks these bytes equal them); the copies let an installed binary
//! run its defaults from any directory: a command given its default path (`--model
//! assets/denoiser.safetensors`, …) reads the file when the working directory has it — a
//! checkout, or a model retrained in place — and these bytes when it does not.

use std::borrow::Cow;
use std::path::Path;

/// `assets/denoiser.safetensors`, the shipped model.
pub const DENOISER: &[u8] = include_bytes!("../assets/denoiser.safetensors");
/// `assets/recognizer.safetensors`, the action recognizer `eval` judges with.
pub const RECOGNIZER: &[u8] = include_bytes!("../assets/recognizer.safetensors");
/// `assets/template-alignment.safetensors`, the demo template's stored alignment.
pub const TEMPLATE_ALIGNMENT: &[u8] = include_bytes!("../assets/template-alignment.safetensors");
/// `assets/template-quadruped.obj`, the demo template (`animate` with no mesh).
pub const TEMPLATE_OBJ: &[u8] = include_bytes!("../assets/template-quadruped.obj");

/// The default paths and the bytes each stands for.
pub const BUILT_IN: [(&str, &[u8]); 4] = [
    ("assets/denoiser.safetensors", DENOISER),
    ("assets/recognizer.safetensors", RECOGNIZER),
    ("assets/template-alignment.safetensors", TEMPLATE_ALIGNMENT),
    ("assets/template-quadruped.obj", TEMPLATE_OBJ),
];

/// The built-in bytes `path` stands for when it is one of [`BUILT_IN`]'s default paths and no
/// such file exists (relative to the working directory); `None` otherwise.
pub fn built_in(path: &Path) -> Option<&'static [u8]> {
    if path.exists() {
        return None;
    }
    BUILT_IN
        .iter()
        .find(|(p, _)| Path::new(p) == path)
        .map(|(_, b)| *b)
}

/// The bytes of `path`: the file when it exists, else the built-in copy of a default path;
/// the read's error otherwise.
pub fn read(path: &Path) -> std::io::Result<Cow<'static, [u8]>> {
    match built_in(path) {
        Some(b) => Ok(Cow::Borrowed(b)),
        None => std::fs::read(path).map(Cow::Owned),
    }
}
