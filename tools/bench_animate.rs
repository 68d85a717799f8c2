//! Benchmark: `spectralflow animate` stage by stage on one animal at several resolutions.
//!
//! The mesh: Quaternius' Horse (`../shared/data/quaternius-animals/Horse.glb`, or
//! `$SPECTRALFLOW_DATA`; 1,093 welded vertices) midpoint-subdivided 1, 3, 4 and 5 times (4.4k,
//! 70k, 280k and 1.1M vertices), written to `target/bench-meshes/`; each is animated (`walk`, 25
//! frames, DDIM 50) by the release binary with `--json`, and the seconds per stage, vertices/s
//! and peak memory are printed as a table. Without the data folder it says so and stops.
//!
//! `cargo run --release --bin bench-animate [-- --max-vertices 1200000]`

use std::path::{Path, PathBuf};
use std::process::Command;

use spectralflow::mesh::{shapes, Mesh, WeldOptions};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let max: usize = args
        .iter()
        .position(|a| a == "--max-vertices")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_200_000);
    let data = std::env::var("SPECTRALFLOW_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let src = data.join("quaternius-animals/Horse.glb");
    if !src.exists() {
        eprintln!(
            "bench-animate: {} not found (set SPECTRALFLOW_DATA)",
            src.display()
        );
        std::process::exit(2);
    }
    let (_, mesh) = Mesh::load(&src, &WeldOptions::default()).expect("Horse.glb");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-meshes");
    std::fs::create_dir_all(&dir).unwrap();
    let exe = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/spectralflow");
    let (mut v, mut f) = (mesh.vertices.clone(), mesh.faces.clone());
    println!("| vertices | load | basis | align | sample | graph | export | total (s) | vertices/s | peak MiB |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for level in 1..=5 {
        let (v2, f2) = shapes::subdivide(&v, &f);
        v = v2;
        f = f2;
        if level == 2 {
            continue;
        }
        if v.len() > max {
            break;
        }
        let path = dir.join(format!("horse-sub{level}.obj"));
        let mut text = String::with_capacity(v.len() * 40);
        for p in &v {
            text.push_str(&format!("v {:.7} {:.7} {:.7}\n", p[0], p[1], p[2]));
        }
        for t in &f {
            text.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
        }
        std::fs::write(&path, text).unwrap();
        let out = Command::new(&exe)
            .arg("animate")
            .arg(&path)
            .args(["--action", "walk", "--json", "--out"])
            .arg(dir.join(format!("horse-sub{level}.glb")))
            .output()
            .expect("run target/release/spectralflow (cargo build --release first)");
        if !out.status.success() {
            eprintln!(
                "{}: {}",
                path.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            std::process::exit(1);
        }
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let s = |k: &str| r["seconds"][k].as_f64().unwrap_or(f64::NAN);
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} | {:.0} |",
            r["vertices"],
            s("load"),
            s("basis"),
            s("align"),
            s("sample"),
            s("graph"),
            s("export"),
            s("total"),
            r["vertices"].as_f64().unwrap() / s("total"),
            r["peak_rss_mib"].as_f64().unwrap_or(f64::NAN)
        );
    }
}
