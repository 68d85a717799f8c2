//! The files in `assets/` are exactly what the project's own generator makes, and the template
//! is a mesh the pipeline can stand on: closed, manifold, genus 0, one component, outward
//! oriented, +Y up and facing +Z like the data. The binary's built-in copies are these files,
//! and an installed binary runs its defaults from a directory without them.
//! The README and `docs/` link only to files and headings that exist.

use std::collections::{HashMap, HashSet};
use std::path::Path;

#[test]
fn template_is_reproducible_from_its_generator() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/template-quadruped.obj");
    let committed = std::fs::read_to_string(&path)
        .expect("assets/template-quadruped.obj (run `cargo run --release --bin make-assets`)");
    assert!(
        committed == spectralflow::mesh::template::quadruped_obj(),
        "assets/template-quadruped.obj differs from tools/make_assets.rs output"
    );
    let (_, m) = spectralflow::Mesh::load(&path, &Default::default()).unwrap();
    assert_eq!(m.vertex_count(), 4700);
    assert_eq!(
        (
            m.report.merged,
            m.report.degenerate_faces,
            m.report.duplicate_faces
        ),
        (0, 0, 0)
    );
}

#[test]
fn template_is_a_closed_oriented_genus_zero_quadruped_facing_plus_z() {
    let (v, f) = spectralflow::mesh::template::quadruped(0.04);
    // Every directed edge appears once and its reverse once: closed, manifold, consistently
    // oriented.
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &f {
        for r in 0..3 {
            *directed.entry((t[r], t[(r + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &c) in &directed {
        assert_eq!(c, 1, "edge {a}-{b} used {c} times in one direction");
        assert_eq!(directed.get(&(b, a)), Some(&1), "edge {a}-{b} has no twin");
    }
    let edges = directed.len() / 2;
    assert_eq!(
        v.len() as i64 - edges as i64 + f.len() as i64,
        2,
        "Euler characteristic (genus 0)"
    );
    let (_, components) = spectralflow::laplacian::components::components(v.len(), &f);
    assert_eq!(components, 1);
    // Outward: positive enclosed volume.
    let vol: f64 = f
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| glam::DVec3::from(v[i as usize]));
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    assert!(vol > 0.3, "enclosed volume {vol}");
    // Orientation: feet on y = 0, the head (highest point) at +Z, symmetric in X.
    let ymin = v.iter().map(|p| p[1]).fold(f64::MAX, f64::min);
    assert!(ymin.abs() < 0.05, "lowest point y = {ymin}");
    let top = v
        .iter()
        .cloned()
        .fold([0.0, f64::MIN, 0.0], |a, p| if p[1] > a[1] { p } else { a });
    assert!(
        top[2] > 0.7,
        "highest point {top:?} is not at the front (+Z)"
    );
    let (xmin, xmax) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p[0]), hi.max(p[0]))
    });
    assert!(
        (xmin + xmax).abs() < 1e-9,
        "not symmetric in x: {xmin} {xmax}"
    );
    // Exactly mirror-symmetric: the grid is symmetric about x = 0.
    let ids: Vec<u32> = (0..v.len() as u32).collect();
    let tree = spectralflow::util::KdTree::new(&v, &ids);
    for p in &v {
        let (_, d2) = tree.nearest([-p[0], p[1], p[2]]).unwrap();
        assert!(
            d2 < 1e-18,
            "the mirror image of {p:?} is not a vertex ({d2})"
        );
    }
    // The alignment's mirror detection finds the x = 0 plane.
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    let m = spectralflow::align::orient::mirror_symmetry(&v, &ops.mass);
    assert!(
        m.normal[0].abs() > 0.99999 && m.asymmetry < 1e-3,
        "mirror plane {:?}, asymmetry {}",
        m.normal,
        m.asymmetry
    );
    let (zmin, zmax) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p[2]), hi.max(p[2]))
    });
    assert!(zmax - zmin > 2.0 * (xmax - xmin), "the long axis is Z");
}

/// `spectralflow::assets` compiles in exactly the files of `assets/` under their default paths.
#[test]
fn built_in_assets_are_the_files() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (path, bytes) in spectralflow::assets::BUILT_IN {
        let file = std::fs::read(root.join(path)).unwrap();
        assert!(
            file == bytes,
            "{path}: the built-in copy differs from the file (rebuild)"
        );
    }
    // A default path that is present is read as a file; an absent one that is not a default is an error.
    assert!(spectralflow::assets::read(std::path::Path::new("no/such/model.safetensors")).is_err());
}

/// From a directory with no `assets/` the main command runs on the built-in model, template and
/// alignment, and writes the same files as from the checkout.
#[test]
fn the_main_command_runs_from_an_empty_directory() {
    let dir = std::env::temp_dir().join(format!("sf-empty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = |cwd: &std::path::Path, out: &std::path::Path| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .current_dir(cwd)
            .args([
                "animate", "--action", "walk", "--frames", "4", "--steps", "3", "--cpu", "--json",
                "--out",
            ])
            .arg(out)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "from {}: {}",
            cwd.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(
            (j["frames"].as_u64(), j["alignment"].as_str()),
            (Some(4), Some("stored"))
        );
    };
    run(&dir, &dir.join("walk.glb"));
    run(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
        &dir.join("checkout.glb"),
    );
    for (a, b) in [
        ("walk.glb", "checkout.glb"),
        ("walk-skinned.glb", "checkout-skinned.glb"),
    ] {
        assert!(
            std::fs::read(dir.join(a)).unwrap() == std::fs::read(dir.join(b)).unwrap(),
            "{a} differs from {b}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `spectralflow actions` lists the shipped model's vocabulary in order, which labels loop, and
/// which the training data had clips of (the recognizer's record): walk loops and was trained,
/// jump is one-shot, no shared source has a `swim` clip.
#[test]
fn actions_lists_the_models_vocabulary() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
        .current_dir(root)
        .args(["actions", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let model =
        spectralflow::denoiser::Model::load(&root.join("assets/denoiser.safetensors")).unwrap();
    let rows = j["actions"].as_array().unwrap();
    let labels: Vec<&str> = rows.iter().map(|r| r["action"].as_str().unwrap()).collect();
    assert_eq!(
        labels,
        model.labels.iter().map(String::as_str).collect::<Vec<_>>()
    );
    let row = |l: &str| rows.iter().find(|r| r["action"] == l).unwrap();
    assert_eq!(
        (
            row("walk")["looping"].as_bool(),
            row("walk")["has_training_clips"].as_bool()
        ),
        (Some(true), Some(true))
    );
    assert_eq!(row("jump")["looping"].as_bool(), Some(false));
    assert_eq!(row("swim")["has_training_clips"].as_bool(), Some(false));
    assert_eq!(j["window"].as_u64(), Some(model.config().frames as u64));
}

/// The shipped model with one entry of its metadata replaced (`config` or `schedule`, a JSON
/// object whose `key` becomes `value`), as another file.
fn model_with(
    dir: &std::path::Path,
    name: &str,
    entry: &str,
    key: &str,
    value: serde_json::Value,
) -> std::path::PathBuf {
    let b =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors"))
            .unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let mut h: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    let mut inner: serde_json::Value =
        serde_json::from_str(h["__metadata__"][entry].as_str().unwrap()).unwrap();
    inner[key] = value;
    h["__metadata__"][entry] = serde_json::Value::String(inner.to_string());
    let mut hj = h.to_string().into_bytes();
    while hj.len() % 8 != 0 {
        hj.push(b' ');
    }
    let mut out = (hj.len() as u64).to_le_bytes().to_vec();
    out.extend(hj);
    out.extend(&b[8 + n..]);
    let p = dir.join(name);
    std::fs::write(&p, out).unwrap();
    p
}

/// A model file whose config claims sizes its tensors cannot have (10⁹ layers, a width of 10⁸,
/// an MLP ratio of 10⁶) or a schedule of 10¹² steps is refused before anything is allocated
/// from those numbers — the file named, exit code 1, no output — instead of aborting on the
/// allocation.
#[test]
fn model_configs_claiming_huge_sizes_are_refused_before_allocating() {
    let d = std::env::temp_dir().join(format!(
        "spectralflow-test-huge-config-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    for (name, entry, key, value, want) in [
        (
            "layers.safetensors",
            "config",
            "layers",
            serde_json::json!(1_000_000_000u64),
            "layers",
        ),
        (
            "width.safetensors",
            "config",
            "coef_dim",
            serde_json::json!(100_000_000u64),
            "coef_dim",
        ),
        (
            "mlp.safetensors",
            "config",
            "mlp_ratio",
            serde_json::json!(1_000_000u64),
            "MLP ratio",
        ),
        (
            "schedule.safetensors",
            "schedule",
            "steps",
            serde_json::json!(1_000_000_000_000u64),
            "schedule",
        ),
    ] {
        let p = model_with(&d, name, entry, key, value);
        let e = spectralflow::denoiser::Model::load(&p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .current_dir(&d)
            .args(["animate", "--action", "walk", "--out", "x.glb", "--model"])
            .arg(&p)
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(1),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(!d.join("x.glb").exists());
    }
    // The unmodified metadata still loads (the rewriting itself is faithful).
    let p = model_with(
        &d,
        "same.safetensors",
        "config",
        "layers",
        serde_json::json!(
            spectralflow::pipeline::load_model(Path::new("assets/denoiser.safetensors"))
                .unwrap()
                .config()
                .layers
        ),
    );
    assert!(spectralflow::denoiser::Model::load(&p).is_ok());
    let _ = std::fs::remove_dir_all(&d);
}

/// Every relative link and image of `README.md` and of `docs/*.md` resolves: the file it names
/// exists, and its `#anchor`, if any, is a heading of the Markdown file it points into (GitHub's
/// anchor slugs), so documentation moved out of the README cannot lose its target silently. And
/// the README stays a five-minute read: at most 300 lines.
#[test]
fn readme_and_docs_links_name_files_and_headings_that_exist() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut docs: Vec<_> = std::fs::read_dir(root.join("docs"))
        .expect("docs/")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    assert!(!docs.is_empty(), "docs/ holds no Markdown file");
    let mut files = vec![root.join("README.md")];
    files.extend(docs);
    let (mut broken, mut relative) = (Vec::new(), 0);
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        relative += markdown_links(&text)
            .iter()
            .filter(|(_, t)| !is_web_link(t))
            .count();
        broken.extend(broken_links(root, file, &text));
    }
    assert!(
        broken.is_empty(),
        "{} of {relative} relative links are broken:\n{}",
        broken.len(),
        broken.join("\n")
    );
    assert!(
        relative > 0,
        "no relative link found: the checker saw nothing"
    );
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(
        lines <= 300,
        "README.md has {lines} lines, the bound is 300: move the detail into docs/"
    );
}

/// The README's first section is "The two commands", holding both as shell blocks in order: the
/// main job on the embedded default (`cargo run --release -- animate …`) and the tests
/// (`cargo test …`), the commands that work on a fresh machine.
#[test]
fn readme_opens_with_the_two_commands() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let start = readme.find("\n## ").expect("README.md has no section");
    let section = &readme[start + 1..];
    assert!(
        section.starts_with("## The two commands\n"),
        "the README's first section is not \"The two commands\": {}",
        section.lines().next().unwrap_or_default()
    );
    let section = &section[..section[1..].find("\n## ").map_or(section.len(), |e| e + 1)];
    let blocks: Vec<&str> = section
        .split("```sh\n")
        .skip(1)
        .map(|b| b.split("```").next().unwrap().trim())
        .collect();
    assert_eq!(blocks.len(), 2, "{blocks:?}");
    assert!(
        blocks[0].starts_with("cargo run --release -- animate "),
        "{}",
        blocks[0]
    );
    assert!(blocks[1].starts_with("cargo test"), "{}", blocks[1]);
}

/// The link checker itself: GitHub's slugs on hand-computed headings (code spans, punctuation,
/// parentheses, `+` leaving a double hyphen, Unicode letters and combining marks kept, the
/// suffixes of repeated headings, no heading inside a fence), and on an in-memory page it reports
/// a missing file, a missing anchor in another file and in its own, each with its line, while
/// links in code spans (one wrapping over a line end), in fenced blocks and to the web are not
/// checked.
#[test]
fn link_checker_slugs_headings_like_github_and_reports_broken_links() {
    for (heading, slug) in [
        ("`spectralflow animate`", "spectralflow-animate"),
        (
            "Where the goals stand with O1",
            "where-the-goals-stand-with-o1",
        ),
        (
            "ZoomOut, with an extrinsic term (2026-12-20)",
            "zoomout-with-an-extrinsic-term-2026-12-20",
        ),
        (
            "The eigensolver against libigl + scipy (`bench-spectrum`)",
            "the-eigensolver-against-libigl--scipy-bench-spectrum",
        ),
        (
            "The motion diagnosis (issue [motion], 2026-12-16)",
            "the-motion-diagnosis-issue-motion-2026-12-16",
        ),
        ("See [the tests](testing.md#x)", "see-the-tests"),
        (
            "\u{108}_0 \u{d7} 3, \u{3c6}\u{303}",
            "\u{109}_0--3-\u{3c6}\u{303}",
        ),
        (
            "The nearest-clip check's ceiling",
            "the-nearest-clip-checks-ceiling",
        ),
    ] {
        assert_eq!(github_slug(heading), slug, "{heading}");
    }
    let anchors = heading_anchors(
        "# Title\n## Tests\n## Tests ##\n```md\n## Not a heading\n```\n    ## Code\n## Tests\n",
    );
    let mut sorted: Vec<&str> = anchors.iter().map(String::as_str).collect();
    sorted.sort();
    assert_eq!(sorted, ["tests", "tests-1", "tests-2", "title"]);

    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let page = "# In memory\n\
        \n\
        A [file](../README.md), [an anchor](../README.md#the-two-commands), [here](#in-memory).\n\
        ![an image](../assets/eval/sheets/demo-walk.png), [the web](https://example.com/no.md).\n\
        A [missing file](missing.md) and [a missing anchor](../README.md#no-such-heading).\n\
        `[a code span](nowhere.md)` and [a missing heading here](#nowhere).\n\
        A span that wraps `over\n\
        [a line end](nowhere.md)` is code too.\n\
        \n\
        ```text\n\
        [in a fence](nowhere.md)\n\
        ```\n";
    let broken = broken_links(root, &root.join("docs/in-memory.md"), page);
    assert_eq!(broken.len(), 3, "{broken:#?}");
    for (b, want) in broken.iter().zip([
        "docs/in-memory.md:5 → missing.md",
        "docs/in-memory.md:5 → ../README.md#no-such-heading",
        "docs/in-memory.md:6 → #nowhere",
    ]) {
        assert!(b.starts_with(want), "{b} (expected {want})");
    }
}

/// GitHub's anchor of a heading: its text (link targets dropped) in lower case, every character
/// but letters, digits, combining marks, spaces, hyphens and underscores dropped, spaces turned
/// into hyphens.
fn github_slug(heading: &str) -> String {
    let mut text = String::new();
    let mut rest = heading;
    while let Some(i) = rest.find("](") {
        text.push_str(&rest[..i]);
        let target = &rest[i + 1..];
        rest = &target[link_target_len(target).unwrap_or(1)..];
    }
    text.push_str(rest);
    let combining = |c: char| {
        matches!(c, '\u{300}'..='\u{36f}' | '\u{1ab0}'..='\u{1aff}' | '\u{1dc0}'..='\u{1dff}')
            || matches!(c, '\u{20d0}'..='\u{20ff}' | '\u{fe20}'..='\u{fe2f}')
    };
    text.trim()
        .to_lowercase()
        .chars()
        .filter(|&c| c.is_alphanumeric() || combining(c) || matches!(c, ' ' | '-' | '_'))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The length of `(target)` at the start of `s` (balanced parentheses, no line break), if any.
fn link_target_len(s: &str) -> Option<usize> {
    let mut depth = 0;
    for (i, c) in s.char_indices() {
        match c {
            '(' => depth += 1,
            ')' if depth == 1 => return Some(i + 1),
            ')' => depth -= 1,
            '\n' => return None,
            _ => {}
        }
    }
    None
}

/// `text` with every fenced code block and every inline code span blanked out (spaces, line
/// breaks kept, so byte offsets and line numbers stay those of `text`).
fn prose_only(text: &str) -> String {
    let mut out = text.as_bytes().to_vec();
    let blank = |out: &mut Vec<u8>, range: std::ops::Range<usize>| {
        for b in &mut out[range] {
            if *b != b'\n' {
                *b = b' ';
            }
        }
    };
    // Fenced blocks: ``` or ~~~ (up to three spaces in), closed by a run at least as long.
    let mut fence: Option<(u8, usize)> = None;
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let trimmed = line.trim_start_matches(' ');
        let indent = line.len() - trimmed.len();
        let run = |ch: u8| trimmed.bytes().take_while(|&b| b == ch).count();
        let opens = [b'`', b'~']
            .into_iter()
            .find(|&ch| indent <= 3 && run(ch) >= 3);
        match (fence, opens) {
            (None, Some(ch)) => fence = Some((ch, run(ch))),
            (Some((ch, n)), _)
                if indent <= 3 && run(ch) >= n && trimmed[run(ch)..].trim().is_empty() =>
            {
                blank(&mut out, offset..offset + line.len());
                fence = None;
            }
            _ => {}
        }
        if fence.is_some() {
            blank(&mut out, offset..offset + line.len());
        }
        offset += line.len();
    }
    // Code spans: a run of n backticks up to the next run of exactly n within the paragraph.
    let bytes = out.clone();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] != b'`' {
            i += 1;
            continue;
        }
        let n = bytes[i..].iter().take_while(|&&b| b == b'`').count();
        let mut j = i + n;
        let mut close = None;
        while j < bytes.len() {
            let blank_line = || {
                let next = bytes[j + 1..].iter().find(|&&b| b != b' ' && b != b'\t');
                next.is_none() || next == Some(&b'\n')
            };
            if bytes[j] == b'\n' && blank_line() {
                break; // a blank line ends the paragraph
            }
            if bytes[j] == b'`' {
                let m = bytes[j..].iter().take_while(|&&b| b == b'`').count();
                if m == n {
                    close = Some(j + m);
                    break;
                }
                j += m;
            } else {
                j += 1;
            }
        }
        match close {
            Some(end) => {
                blank(&mut out, i..end);
                i = end;
            }
            None => i += n,
        }
    }
    String::from_utf8(out).expect("blanking whole bytes keeps UTF-8")
}

/// Every inline link and image target `[text](target)` / `![alt](target)` outside code, with its
/// 1-based line.
fn markdown_links(text: &str) -> Vec<(usize, String)> {
    let prose = prose_only(text);
    let mut links = Vec::new();
    let mut from = 0;
    while let Some(i) = prose[from..].find("](").map(|i| from + i) {
        let target = &prose[i + 1..];
        from = i + 2;
        let Some(len) = link_target_len(target) else {
            continue;
        };
        let inner = target[1..len - 1].trim();
        let inner = inner.split_whitespace().next().unwrap_or_default(); // a title after it
        let inner = inner.trim_start_matches('<').trim_end_matches('>');
        let line = 1 + prose[..i].matches('\n').count();
        links.push((line, inner.to_string()));
        from = i + 1 + len;
    }
    links
}

/// Whether a link target leaves the repository (`https:`, `mailto:`, …).
fn is_web_link(target: &str) -> bool {
    target.contains("://") || target.starts_with("mailto:")
}

/// The anchors GitHub gives the headings of a Markdown text (ATX headings outside fences; a
/// repeated slug gets `-1`, `-2`, …).
fn heading_anchors(text: &str) -> HashSet<String> {
    let mut anchors = HashSet::new();
    let mut repeats: HashMap<String, usize> = HashMap::new();
    for (line, prose) in text.lines().zip(prose_only(text).lines()) {
        let trimmed = line.trim_start_matches(' ');
        let hashes = trimmed.bytes().take_while(|&b| b == b'#').count();
        let heading = &trimmed[hashes..];
        if prose.trim().is_empty()
            || line.len() - trimmed.len() > 3
            || !(1..=6).contains(&hashes)
            || !(heading.is_empty() || heading.starts_with(' '))
        {
            continue;
        }
        let heading = heading.trim();
        let heading = match heading.trim_end_matches('#') {
            open if open.is_empty() || open.ends_with(' ') => open.trim_end(),
            _ => heading,
        };
        let base = github_slug(heading);
        let mut slug = base.clone();
        while anchors.contains(&slug) {
            let n = repeats.entry(base.clone()).or_insert(0);
            *n += 1;
            slug = format!("{base}-{n}");
        }
        anchors.insert(slug);
    }
    anchors
}

/// `file:line → target (why)` for each relative link of `text` (the contents of `file`) whose file
/// does not exist, or whose `#anchor` is no heading of the Markdown file it names (`text` itself
/// for a bare `#anchor`).
fn broken_links(root: &Path, file: &Path, text: &str) -> Vec<String> {
    let dir = file.parent().unwrap();
    let name = file
        .strip_prefix(root)
        .unwrap_or(file)
        .display()
        .to_string();
    let mut broken = Vec::new();
    for (line, target) in markdown_links(text) {
        if is_web_link(&target) || target.is_empty() {
            continue;
        }
        let (path, anchor) = target.split_once('#').unwrap_or((&target, ""));
        let resolved = dir.join(path.replace("%20", " "));
        let why = if !path.is_empty() && !resolved.exists() {
            Some(format!("no file {}", resolved.display()))
        } else if anchor.is_empty() || !(path.is_empty() || path.ends_with(".md")) {
            None
        } else {
            let other = (!path.is_empty()).then(|| std::fs::read_to_string(&resolved).unwrap());
            let anchors = heading_anchors(other.as_deref().unwrap_or(text));
            (!anchors.contains(anchor)).then(|| format!("no heading with the anchor #{anchor}"))
        };
        if let Some(why) = why {
            broken.push(format!("{name}:{line} → {target} ({why})"));
        }
    }
    broken
}
