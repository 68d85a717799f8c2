//! A contact sheet of a real animated clip, rendered like `animate --sheet` renders generated
//! motion, so the two can be compared side by side.
//!
//! `cargo run --release --bin clip-sheet -- FILE.glb CLIP OUT.png [--frames 25] [--fps 30] [--tiles 8] [--k K] [--lambda 1e-3] [--clips-from RIG.glb]`
//!
//! With `--clips-from RIG.glb` the clips are RIG's, applied to FILE's body by joint name (as the
//! data set builder does for a skinned body without clips of its own).
//!
//! With `--k K` every frame is first reconstructed in the rest mesh's K lowest eigenvectors by
//! Eq. (3) (λ_Lap = λ_ℓ2 = `--lambda`, default 1e-3, the paper's term, as the data set builder
//! does), so the sheet
//! shows what K coefficients can express of the clip; it also prints how much of the motion
//! (RMS displacement from frame 0) they keep, for the lowest quarter of the vertices (a standing
//! animal's legs and feet) and for the rest.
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
            Some(i) => args
                .get(i + 1)
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| format!("{name} needs a number")),
            None => Ok(default),
        }
    };
    let positional: Vec<&String> = args
        .iter()
        .enumerate()
        .filter(|(i, a)| !a.starts_with("--") && (*i == 0 || !args[i - 1].starts_with("--")))
        .map(|(_, a)| a)
        .collect();
    let [file, clip, out] = positional[..] else {
        return Err(
            "usage: clip-sheet FILE.glb CLIP OUT.png [--frames 25] [--fps 30] [--tiles 8]".into(),
        );
    };
    let (frames, fps, tiles) = (
        flag("--frames", 25.0)? as usize,
        flag("--fps", 30.0)?,
        flag("--tiles", 8.0)? as usize,
    );
    let k = flag("--k", 0.0)? as usize;
    let lambda = flag("--lambda", 1e-3)?;
    let path = PathBuf::from(file);
    let mut anim = AnimatedGltf::open(&path).map_err(|e| e.to_string())?;
    if let Some(i) = args.iter().position(|a| a == "--clips-from") {
        let donor = AnimatedGltf::open(&PathBuf::from(
            args.get(i + 1).ok_or("--clips-from needs a file")?,
        ))
        .map_err(|e| e.to_string())?;
        let (body, report) = anim.with_clips_of(&donor);
        eprintln!("{report:?}");
        anim = body;
    }
    let clips = anim.clips();
    let index = match clip.parse::<usize>() {
        Ok(i) if i < clips.len() => i,
        _ => {
            let lower = clip.to_lowercase();
            let hits: Vec<_> = clips
                .iter()
                .filter(|c| c.name.to_lowercase() == lower)
                .chain(
                    clips
                        .iter()
                        .filter(|c| c.name.to_lowercase().contains(&lower)),
                )
                .collect();
            let names: Vec<&str> = clips.iter().map(|c| c.name.as_str()).collect();
            match hits.first() {
                Some(c)
                    if hits.iter().all(|h| h.index == c.index)
                        || c.name.to_lowercase() == lower =>
                {
                    c.index
                }
                _ => {
                    return Err(format!(
                        "{}: no single clip named `{clip}`; the clips are {names:?}",
                        path.display()
                    ))
                }
            }
        }
    };
    let mut posed = anim.sample(index, fps).map_err(|e| e.to_string())?;
    posed.truncate(frames.max(1));
    let raw = load_raw(&path).map_err(|e| e.to_string())?;
    let mut triangles = raw.triangles.clone();
    if k > 0 {
        use spectralflow::reconstruct::{Reconstructor, SmoothnessTerm};
        let mesh =
            spectralflow::mesh::Mesh::from_raw(&raw, &spectralflow::mesh::WeldOptions::default())
                .map_err(|e| e.to_string())?;
        let ops = spectralflow::laplacian::Operators::build(&mesh, &Default::default());
        let basis = spectralflow::spectrum::eigenbasis(
            &ops.laplacian,
            &ops.mass,
            &spectralflow::spectrum::EigenOptions::smooth(k, &mesh.vertices),
        )
        .map_err(|e| e.to_string())?;
        let rec = Reconstructor::new(
            basis.vectors.as_ref(),
            &ops.mass,
            &ops.laplacian,
            lambda,
            lambda,
            SmoothnessTerm::Paper,
        )
        .map_err(|e| e.to_string())?;
        let welded: Vec<Vec<[f64; 3]>> = posed
            .iter()
            .map(|f| mesh.weld_positions(&path, f).map_err(|e| e.to_string()))
            .collect::<Result<_, _>>()?;
        posed = welded
            .iter()
            .map(|w| -> Result<Vec<[f64; 3]>, String> {
                let c = rec
                    .coefficients(faer::Mat::from_fn(w.len(), 3, |i, j| w[i][j]).as_ref())
                    .map_err(|e| e.to_string())?;
                let v = rec.decode(c.as_ref());
                Ok((0..v.nrows())
                    .map(|i| [v[(i, 0)], v[(i, 1)], v[(i, 2)]])
                    .collect())
            })
            .collect::<Result<_, _>>()?;
        // How much of the motion the coefficients keep: RMS displacement from frame 0 of the
        // lowest quarter of the rest mesh's vertices (legs and feet of a standing animal) and of
        // the rest, real against reconstructed.
        let mut order: Vec<usize> = (0..mesh.vertex_count()).collect();
        order.sort_by(|&a, &b| mesh.vertices[a][1].total_cmp(&mesh.vertices[b][1]));
        let low: Vec<usize> = order[..order.len() / 4].to_vec();
        let high: Vec<usize> = order[order.len() / 4..].to_vec();
        let rms = |frames: &[Vec<[f64; 3]>], set: &[usize]| -> f64 {
            let mut s = 0.0;
            for f in frames {
                for &i in set {
                    s += (0..3)
                        .map(|c| (f[i][c] - frames[0][i][c]).powi(2))
                        .sum::<f64>();
                }
            }
            (s / (frames.len() * set.len()).max(1) as f64).sqrt()
        };
        println!(
            "motion kept by k = {k}: lowest quarter of the vertices {:.4} of {:.4} ({:.0}%), the rest {:.4} of {:.4} ({:.0}%) (RMS displacement from frame 0, unit-sphere units)",
            rms(&posed, &low),
            rms(&welded, &low),
            100.0 * rms(&posed, &low) / rms(&welded, &low).max(1e-300),
            rms(&posed, &high),
            rms(&welded, &high),
            100.0 * rms(&posed, &high) / rms(&welded, &high).max(1e-300)
        );
        triangles = mesh.faces.clone();
    }
    let backend = Backend::Gpu(Box::new(
        spectralflow::gpu::Gpu::new().map_err(|e| e.to_string())?,
    ));
    let (shown, _) = render_sheet(&backend, &PathBuf::from(out), &posed, &triangles, tiles, 4)
        .map_err(|e| e.to_string())?;
    println!(
        "{}: clip `{}`, frames {shown:?} of {} → {out}",
        path.display(),
        clips[index].name,
        posed.len()
    );
    Ok(())
}
