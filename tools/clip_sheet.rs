//! A contact sheet of a real animated clip, rendered like `animate --sheet` renders generated
//! motion, so the two can be compared side by side.
//!
//! `cargo run --release --bin clip-sheet -- FILE.glb CLIP OUT.png [--frames 25] [--fps 30] [--tiles 8]`
//!
//! CLIP is a clip's name (case-insensitive; a unique substring will do) or its number. The
//! first `--frames` frames at `--fps` are shown (the window a training sample covers), posed by
//! the data reader (`data::gltf_anim`), in the file's frame (+Y up for glTF).

use std::path::PathBuf;

use spectralflow::animate::preview::render_sheet;
use spectralflow::data::gltf_anim::AnimatedGltf;
use spectralflow::gpu::backend::Backend;
use spectralflow::mesh::io::load_raw;

fn main() {
    if let Err(e) = run() {
        eprintln!("clip-sheet: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str, default: f64| -> Result<f64, String> {
        match args.iter().position(|a| a == name) {
            Some(i) => args.get(i + 1).and_then(|s| s.parse().ok()).ok_or_else(|| format!("{name} needs a number")),
            None => Ok(default),
        }
    };
    let positional: Vec<&String> = args.iter().enumerate().filter(|(i, a)| !a.starts_with("--") && (*i == 0 || !args[i - 1].starts_with("--"))).map(|(_, a)| a).collect();
    let [file, clip, out] = positional[..] else {
        return Err("usage: clip-sheet FILE.glb CLIP OUT.png [--frames 25] [--fps 30] [--tiles 8]".into());
    };
    let (frames, fps, tiles) = (flag("--frames", 25.0)? as usize, flag("--fps", 30.0)?, flag("--tiles", 8.0)? as usize);
    let path = PathBuf::from(file);
    let anim = AnimatedGltf::open(&path).map_err(|e| e.to_string())?;
    let clips = anim.clips();
    let index = match clip.parse::<usize>() {
        Ok(i) if i < clips.len() => i,
        _ => {
            let lower = clip.to_lowercase();
            let hits: Vec<_> = clips.iter().filter(|c| c.name.to_lowercase() == lower).chain(clips.iter().filter(|c| c.name.to_lowercase().contains(&lower))).collect();
            let names: Vec<&str> = clips.iter().map(|c| c.name.as_str()).collect();
            match hits.first() {
                Some(c) if hits.iter().all(|h| h.index == c.index) || c.name.to_lowercase() == lower => c.index,
                _ => return Err(format!("{}: no single clip named `{clip}`; the clips are {names:?}", path.display())),
            }
        }
    };
    let mut posed = anim.sample(index, fps).map_err(|e| e.to_string())?;
    posed.truncate(frames.max(1));
    let raw = load_raw(&path).map_err(|e| e.to_string())?;
    let backend = Backend::Gpu(Box::new(spectralflow::gpu::Gpu::new().map_err(|e| e.to_string())?));
    let shown = render_sheet(&backend, &PathBuf::from(out), &posed, &raw.triangles, tiles, 4).map_err(|e| e.to_string())?;
    println!("{}: clip `{}`, frames {shown:?} of {} → {out}", path.display(), clips[index].name, posed.len());
    Ok(())
}
