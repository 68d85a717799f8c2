//! Atomic output: write to a temporary file beside the target, then rename, so that a failure
//! never leaves a half-written file under the user's chosen name; [`Staging`] does the same
//! for a command's whole set of outputs (all appear, or none); [`cleanup_on_signal`] removes
//! what is in flight when the process is interrupted.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Temporary files and staging folders in flight, removed on SIGINT / SIGTERM.
static IN_FLIGHT: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn track(path: &Path) {
    if let Ok(mut v) = IN_FLIGHT.lock() {
        v.push(path.to_path_buf());
    }
}

fn untrack(path: &Path) {
    if let Ok(mut v) = IN_FLIGHT.lock() {
        if let Some(i) = v.iter().rposition(|p| p == path) {
            v.swap_remove(i);
        }
    }
}

/// Writes `path` atomically with the bytes produced by `fill`.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{}.{}.tmp", name, std::process::id()));
    track(&tmp);
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::new(file);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    untrack(&tmp);
    result
}

/// A command's outputs written into hidden staging folders beside their targets
/// (`.spectralflow-staging-<pid>`) and moved into place together by [`Staging::commit`]; a
/// staging dropped uncommitted (an error on the way) removes everything it staged.
#[derive(Default)]
pub struct Staging {
    /// Staging folders made, each with its target folder.
    dirs: Vec<(PathBuf, PathBuf)>,
    /// Staged files and their targets.
    files: Vec<(PathBuf, PathBuf)>,
}

impl Staging {
    pub fn new() -> Staging {
        Staging::default()
    }

    fn dir_for(&mut self, target_dir: &Path) -> std::io::Result<PathBuf> {
        let target_dir = if target_dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            target_dir
        };
        if let Some((s, _)) = self.dirs.iter().find(|(_, t)| t == target_dir) {
            return Ok(s.clone());
        }
        std::fs::create_dir_all(target_dir)?;
        let s = target_dir.join(format!(".spectralflow-staging-{}", std::process::id()));
        std::fs::create_dir_all(&s)?;
        track(&s);
        self.dirs.push((s.clone(), target_dir.to_path_buf()));
        Ok(s)
    }

    /// Where to write the file that will become `target`.
    pub fn file(&mut self, target: &Path) -> std::io::Result<PathBuf> {
        let name = target.file_name().ok_or_else(|| {
            std::io::Error::other(format!("{}: not a file name", target.display()))
        })?;
        let staged = self
            .dir_for(target.parent().unwrap_or(Path::new(".")))?
            .join(name);
        self.files.push((staged.clone(), target.to_path_buf()));
        Ok(staged)
    }

    /// A folder to write files into that will appear in `target_dir` (made if needed); each
    /// file written there must be [`Staging::adopt`]ed.
    pub fn folder(&mut self, target_dir: &Path) -> std::io::Result<PathBuf> {
        self.dir_for(target_dir)
    }

    /// Records files written into a staging folder: each becomes the file of the same name in
    /// that folder's target. Returns the targets.
    pub fn adopt(&mut self, staged: &[PathBuf]) -> Vec<PathBuf> {
        staged
            .iter()
            .map(|s| {
                let target = self
                    .dirs
                    .iter()
                    .find(|(d, _)| s.parent() == Some(d.as_path()))
                    .map(|(_, t)| t.join(s.file_name().unwrap_or_default()))
                    .unwrap_or_else(|| s.clone());
                self.files.push((s.clone(), target.clone()));
                target
            })
            .collect()
    }

    /// Moves every staged file into place and removes the staging folders.
    pub fn commit(mut self) -> std::io::Result<()> {
        for (s, t) in std::mem::take(&mut self.files) {
            if s.exists() {
                std::fs::rename(&s, &t)?;
            }
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        for (s, _) in &self.files {
            let _ = std::fs::remove_file(s);
        }
        for (d, _) in &self.dirs {
            let _ = std::fs::remove_dir_all(d);
            untrack(d);
        }
    }
}

/// Blocks SIGINT and SIGTERM in this thread (and every thread it spawns after) and starts a
/// thread that waits for them: on one it removes the temporary files and staging folders in
/// flight and exits with 128 + the signal. Call first thing in `main`, before any thread
/// exists. (Unix; elsewhere nothing is done.)
pub fn cleanup_on_signal() {
    #[cfg(unix)]
    // SAFETY: plain libc calls on a zeroed, locally owned `sigset_t`; the mask is set before
    // any other thread exists (the caller's contract), and `sigwait` is called with that set.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        if libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
            return;
        }
        let set = set;
        std::thread::spawn(move || {
            let mut sig: libc::c_int = 0;
            // SAFETY: `set` is a valid initialized signal set owned by this closure.
            if libc::sigwait(&set, &mut sig) == 0 {
                let paths: Vec<PathBuf> = IN_FLIGHT.lock().map(|v| v.clone()).unwrap_or_default();
                for p in paths {
                    if p.is_dir() {
                        let _ = std::fs::remove_dir_all(&p);
                    } else {
                        let _ = std::fs::remove_file(&p);
                    }
                }
                std::process::exit(128 + sig);
            }
        });
    }
}
